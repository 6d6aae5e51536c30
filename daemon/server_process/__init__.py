"""The service's server process: everything of ``scorbotd`` that is not the control loop.

The operator socket and its request parsing and trajectory validation
(:mod:`~daemon.server_process.operator_server`), the loop's proxy over the channels
(:mod:`~daemon.server_process.loop_proxy`), the telemetry writer fed from the shared-memory ring
(:mod:`~daemon.server_process.telemetry_drain`), the systemd watchdog and the log lines
(:mod:`~daemon.server_process.monitor`).  :mod:`daemon.service` assembles both processes.
"""
