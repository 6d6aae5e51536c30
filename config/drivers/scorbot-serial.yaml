# Options of the scorbot-serial driver (drivers/serial_box.py, SerialBoxOptions; docs/protocol-serial.md).
# The Scorbot serial box, protocol v1 of shared/design/protocols.md section 1.  Every key but
# port is optional; an unknown key is an error naming it.  For the emulator, run
# `scorbot-box-emulator --box duty_permille_per_u=417` and set port to the path it prints.
port: /dev/scorbot-box         # the udev rule's name (systemd/99-scorbot.rules); a device path or pyserial URL
baudrate: 1000000              # UART 8N1 (a USB CDC-ACM box ignores it)
reply_timeout_s: null          # deadline of one reply [s]; null: 0.4 x loop period (4 ms at 100 Hz)
open_timeout_s: 0.5            # open(): deadline of INFO after HELLO (a USB box may still boot) [s]
max_consecutive_misses: 3      # misses in a row before TimeoutError (safety.driver_miss_span_s: when it faults)
watchdog_ms: 50                # box watchdog (SET_WATCHDOG at open), 10..1000 [ms]
# u = 1 is about 10 V at the motor (paper-model.md 1.5): 10 V of the 24 V supply = 417 per mille.
duty_permille_per_u: 417.0
# The motors are 12 V: never more than half of the 24 V supply (u_limit becomes 500/417 = 1.2,
# so the arm's u_max of 1 stays the effective limit).
duty_limit_permille: 500
require_firmware_prefix: null  # e.g. "scorbot-box" to refuse any other firmware
write_timeout_s: 0.05          # deadline of writing one frame to the port [s]
