"""Time and safety: the fixed-period loop, the safety state machine and watchdogs, joint limits,
homing, telemetry, the operator socket, the ``scorbotd`` service and the ``scorbotctl`` CLI."""
