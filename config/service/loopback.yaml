# Deployment: the software loopback plant (drivers/loopback.py).  No hardware and no root:
# the socket goes to $XDG_RUNTIME_DIR/scorbot (or /run/scorbot as root), runs to
# ~/.local/state/scorbot/runs, unless --socket / --run-dir or SCORBOT_* say otherwise.
# Relative paths are relative to this file.  Precedence and every key: docs/operations.md.
format: 1
description: Simulated Scorbot-ER 4pc on the loopback driver (no hardware)
arm: ../arm/scorbot-er4pc.yaml
driver:
  name: loopback
  options: ../drivers/loopback.yaml
  override:                    # merged over the options file
    sim:
      # The box's 50 ms watchdog assumes a real-time loop; a loopback daemon on a busy desktop
      # without SCHED_FIFO can stall longer than that now and then.
      watchdog_timeout_s: 0.3
controllers:
  pd: ../controllers/pd.yaml
  dhp: ../controllers/dhp.yaml
  mnn: ../controllers/mnn.yaml
  hold: ../controllers/hold.yaml
loop:
  period_s: 0.01               # the article's h = 0.01 s
safety: {}
service:
  socket_path: null            # null: $RUNTIME_DIRECTORY, $XDG_RUNTIME_DIR/scorbot, /run/scorbot
  socket_group: null           # a developer's own daemon: the user's own group is enough
  socket_mode: "0660"
  run_dir: null                # null: $STATE_DIRECTORY/runs, ~/.local/state/scorbot/runs, /var/lib/scorbot/runs
  log_level: info
  status_summary_interval_s: 60.0
