"""The one exception tree of fplir-companion.

::

    FplirError                       anything this project raises on purpose
    ├── ConfigError(ValueError)      a user's file or argument is wrong (names file and key)
    │   └── PathFileError            a path file is wrong
    ├── LinkError(ConnectionError)   the MAVLink link cannot be opened or is lost
    │   └── NoHeartbeat              no autopilot HEARTBEAT within a wait (it may yet boot)
    ├── GuidanceError(ValueError)    guidance was asked something it cannot answer
    └── MissionError(RuntimeError)   the mission could not be flown (failsafe, refusal, timeout)
        └── AutopilotSetupError      the autopilot's parameters forbid it (checked before flight)

User mistakes (``ConfigError``, ``LinkError`` on start-up, ``AutopilotSetupError``) become one line on stderr and exit
code 2 in the command line; they never surface as a traceback.
"""

from __future__ import annotations


class FplirError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(FplirError, ValueError):
    """A configuration file, path file or command-line value is invalid.

    Parameters
    ----------
    source:
        The file (or ``"--option"``) the bad value came from.
    key:
        The dotted key inside that source, or ``""`` when the whole source is wrong.
    reason:
        What is wrong, in plain words.
    """

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source = source
        self.key = key
        self.reason = reason
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {reason}")


class PathFileError(ConfigError):
    """A path file (TOML, QGC .plan or WPL) is invalid."""


class LinkError(FplirError, ConnectionError):
    """The MAVLink connection could not be opened, or the autopilot stopped answering."""


class NoHeartbeat(LinkError):
    """No autopilot HEARTBEAT arrived within a wait: the autopilot may still be booting."""


class GuidanceError(FplirError, ValueError):
    """Guidance was given input it cannot work with (e.g. a non-finite position)."""


class MissionError(FplirError, RuntimeError):
    """The mission could not be completed: a failsafe, a refused command or a timeout."""


class AutopilotSetupError(MissionError):
    """The autopilot is not set up for what the mission needs (a parameter that forbids it, or
    one that never answers), found before anything moves: one line naming it."""
