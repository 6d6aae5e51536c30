"""What crosses between the service's two processes (docs/architecture.md, "Two processes").

The formats here are shared by both ends, and each class says which end uses which part:

- :mod:`daemon.ipc.status_shm`: the status, written by the loop process once a cycle into shared
  memory under a sequence lock, read by the server process (a reader never sees a torn snapshot).
- :mod:`daemon.ipc.telemetry_ring`: the telemetry records, written by the loop process into
  chunk slots of a shared-memory ring, drained by the server process's telemetry writer.
- :mod:`daemon.ipc.frames`: requests and replies, length-prefixed frames over a socket pair.
- :mod:`daemon.ipc.stop_datagram`: stop and estop datagrams, from ``scorbotctl`` straight to the
  loop process, and their answers.
"""
