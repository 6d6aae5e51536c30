"""The service's loop process: the control loop and nothing else that runs Python code.

:mod:`daemon.service` builds the :class:`~daemon.loop.ControlLoop` with this package's
:class:`~daemon.loop_process.endpoint.LoopEndpoint` hooks and forks; the child runs
:func:`daemon.loop_process.main.run`.  The loop core itself (daemon/loop.py, activity, safety,
limits, measurement, homing, clock, telemetry sessions) is the same code ``scorbotctl simulate``
runs in-process; this package only adds the loop's ends of the channels to the server process
(docs/architecture.md, "Two processes").
"""
