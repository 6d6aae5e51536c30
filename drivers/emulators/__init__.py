"""Device emulators: the serial box on a pseudo-terminal and the CAN DAQ node on any python-can
bus, both over the same simulated arm as the loopback driver and the same wire codecs as the
drivers."""
