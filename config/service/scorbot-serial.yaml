# Deployment: the real arm through the serial box (drivers/serial_box.py, protocol v1 over USB
# CDC-ACM).  Under systemd (systemd/scorbotd.service) the socket is /run/scorbot/scorbotd.sock
# and runs go to /var/lib/scorbot/runs.  Copy to /etc/scorbot/scorbotd.yaml and point the
# includes at /opt/scorbot-dhp/config/... (docs/operations.md).  Relative paths: to this file.
format: 1
description: Scorbot-ER 4pc on the serial box (/dev/scorbot-box)
arm: ../arm/scorbot-er4pc.yaml
driver:
  name: scorbot-serial
  options: ../drivers/scorbot-serial.yaml   # port: /dev/scorbot-box (the udev rule's name)
controllers:
  pd: ../controllers/pd.yaml
  dhp: ../controllers/dhp.yaml
  mnn: ../controllers/mnn.yaml
  hold: ../controllers/hold.yaml
loop:
  period_s: 0.01
  # A real arm: the loop thread on SCHED_FIFO (below the unit's LimitRTPRIO=80) with the whole
  # process locked in memory (the unit's LimitMEMLOCK=infinity).  Without them a loaded host
  # misses reply deadlines (docs/operations.md "Timing").  Not granted: a warning at start.
  realtime_priority: 70
  lock_memory: true
safety: {}
# motor_direction: [1, 1, 1]  # this arm's motor wiring; scorbotctl commission --write sets it
service:
  socket_path: null            # $RUNTIME_DIRECTORY/scorbotd.sock under systemd
  socket_group: scorbot        # operators join this group (systemd/scorbotd.sysusers.conf)
  socket_mode: "0660"
  run_dir: null                # $STATE_DIRECTORY/runs under systemd
  log_level: info
  status_summary_interval_s: 60.0
