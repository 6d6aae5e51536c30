"""The hardware boundary: one driver contract (``drivers.base``), the registry, the loopback
plant, the Scorbot serial box and the CAN DAQ, their wire codecs, and the device emulators.

Importing this package imports neither pyserial nor python-can; a driver imports its library
when it is opened."""
