"""Every exception class of the project survives pickling: type, message and attributes.

A process pool's parent unpickles the error a worker raised.  ``BaseException`` pickles as
``type(self)(*self.args)``, which fails for a class whose ``__init__`` takes other arguments than
its message: bench/plant_seeds.py with ``--jobs 2`` and a wrong ``--set`` once died with
"BrokenProcessPool ... ConfigError.__init__() missing 3 required positional arguments" in place
of the ConfigError naming the key.  The classes are discovered, so a new error class with its own
constructor fails here until it gets an example (and, if needed, a ``__reduce__``).
"""
from __future__ import annotations

import importlib
import inspect
import pickle
import pkgutil

import pytest

from config.schema import ConfigError, FieldValueError
from controller.base import ControllerDiverged
from controller.trajectory import TrajectoryLimitError
from daemon.protocol import ProtocolError
from drivers import serial_codec as wire
from drivers.serial_box import BoxError

PACKAGES = ("config", "controller", "drivers", "daemon", "research")

#: One instance of each class whose constructor is not ``(message)``.
EXAMPLES: dict[type, BaseException] = {
    ConfigError: ConfigError("cell.yaml", "dhp.gains.k_d", [1.0, 2.0], "each value in (0, 2)", line=7),
    FieldValueError: FieldValueError("k_d", 3.0, "in (0, 2)"),
    ControllerDiverged: ControllerDiverged("actor weights joint 2", 1e9, bound=1e6),
    TrajectoryLimitError: TrajectoryLimitError("S->G", 2, 1.25, "velocity", 2.5, "|q'| <= 2.0 rad/s"),
    BoxError: BoxError("/dev/ttyACM0", wire.Read(), 3),
    ProtocolError: ProtocolError("bad_request", "unknown command 'jump'", request_id=12),
    wire.CodecError: wire.CodecError("frame of 3 bytes", msg_type=0x11, seq=4),
}


def _project_exception_classes() -> list[type]:
    found: dict[str, type] = {}
    for name in PACKAGES:
        package = importlib.import_module(name)
        for info in pkgutil.walk_packages(package.__path__, f"{name}."):
            if info.name.rsplit(".", 1)[-1] == "__main__":
                continue
            module = importlib.import_module(info.name)
            for cls in vars(module).values():
                if inspect.isclass(cls) and issubclass(cls, BaseException) and cls.__module__ == module.__name__:
                    found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return [found[k] for k in sorted(found)]


def _own_constructor(cls: type) -> bool:
    """Whether a class of the project in ``cls``'s MRO defines ``__init__``."""
    return any("__init__" in vars(base) for base in cls.__mro__
               if base.__module__.split(".")[0] in PACKAGES)


CLASSES = _project_exception_classes()


def test_the_discovery_finds_the_project_errors() -> None:
    names = {c.__name__ for c in CLASSES}
    assert {"ConfigError", "ControllerDiverged", "CodecError", "DriverIOError", "SweepError"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: f"{c.__module__}.{c.__qualname__}")
def test_the_error_survives_a_pickle_round_trip(cls: type) -> None:
    if cls in EXAMPLES:
        error = EXAMPLES[cls]
    elif not _own_constructor(cls):
        error = cls("what went wrong")
    else:
        example = next((e for k, e in EXAMPLES.items() if issubclass(cls, k) and type(e) is k), None)
        assert example is not None, f"{cls.__qualname__} has its own constructor: add an example to EXAMPLES"
        _, args, *state = example.__reduce__()   # a subclass keeping its parent's constructor: rebuilt
        error = cls(*args)                       # from the parent's example as pickle would
        error.__dict__.update(*state)
    error.__notes__ = ["a note added on the way"]
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is type(error)
    assert str(copy) == str(error)
    assert copy.args == error.args
    assert {k: repr(v) for k, v in vars(copy).items()} == {k: repr(v) for k, v in vars(error).items()}
    if isinstance(error, OSError):     # OSError pickles these apart from args and __dict__
        assert (copy.errno, copy.strerror, copy.filename) == (error.errno, error.strerror, error.filename)


def test_an_os_error_with_errno_and_file_keeps_them() -> None:
    from drivers.base import DriverIOError

    error = DriverIOError(5, "Input/output error", "/dev/scorbot-box")
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.errno, copy.strerror, copy.filename, str(copy)) == (5, "Input/output error", "/dev/scorbot-box",
                                                                      str(error))
