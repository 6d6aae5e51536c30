# Options of the daq-can driver (drivers/daq_can.py, DaqCanOptions; docs/protocol-can.md).
# The CAN DAQ node (dSPACE-like shim), protocol v1 of shared/design/protocols.md section 2.
# For the emulator in one process use interface: virtual with any channel name; on a Linux
# host with vcan, run `scorbot-daq-emulator --interface socketcan --channel vcan0` and point
# this file at vcan0.
interface: socketcan         # python-can interface: socketcan, virtual, pcan, kvaser, ...
channel: can0                # netdev (socketcan takes its bit rate from `ip link set can0 type can bitrate ...`)
bitrate: 1000000             # [bit/s]; 500000 is enough up to a 500 Hz loop
node_id: 1                   # CANopen node id N (1..127): ids 0x180+N, 0x200+N, 0x280+N, 0x700+N
sync_reply_timeout_s: null   # wait for ENC12 + ENC3_IO after a SYNC [s]; null: 0.4 x loop period
sync_counter: true           # SYNC with the cycle counter (v1); false: plain CANopen SYNC (v1.1)
max_consecutive_misses: 3    # SYNCs without a reply in one read() before TimeoutError
heartbeat_timeout_s: 0.35    # 3.5 heartbeat periods without HEARTBEAT -> "heartbeat" fault
open_timeout_s: 1.0          # open(): wait for a heartbeat, then for the operational state
mv_per_u: 10000.0            # DAC millivolts for u = 1 (u = +-1 is about +-10 V)
mv_limit: 10000              # largest |DAC| the driver sends [mV] (the DAC's range is +-10000)
