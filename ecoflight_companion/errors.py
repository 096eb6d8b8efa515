"""The named errors of the product, and the exit code each one means.

Every error the programs report to a person derives from `EcoFlightError`
and carries one sentence (which file, which key, which value, what was
expected). The CLI maps `exit_code` to the process exit status:

==== =======================================================
code meaning
==== =======================================================
2    bad input (map, profile, arguments, mission file, goal)
3    no path exists
4    battery insufficient for the plan
5    link or autopilot error (timeout, rejected upload)
6    the mission read back differs from the one uploaded
==== =======================================================
"""


class EcoFlightError(Exception):
    """Base of every error reported to a person; the message is one sentence."""

    exit_code = 1


class InputError(EcoFlightError):
    """Something the user supplied is malformed or out of range."""

    exit_code = 2


class MapError(InputError):
    """An obstacle map file or array is missing, malformed or absurd."""


class ProfileError(InputError):
    """A drone profile (TOML) is missing a field, or a field is invalid."""


class PlanInputError(InputError):
    """A start or goal is outside the map, inside an obstacle or above the ceiling."""


class MissionError(InputError):
    """Waypoints cannot become a mission, or a mission file is malformed."""


class NoPathError(EcoFlightError):
    """No collision-free path joins start and goal."""

    exit_code = 3


class InsufficientBattery(EcoFlightError):
    """The planned flight needs more energy than the battery has above its reserve."""

    exit_code = 4


class LinkError(EcoFlightError):
    """The autopilot did not answer, or refused what was asked of it."""

    exit_code = 5


class VerificationError(EcoFlightError):
    """The mission read back from the vehicle differs from the one uploaded."""

    exit_code = 6


class Interrupted(EcoFlightError):
    """SIGINT or SIGTERM arrived during a mission transfer, which was finished first."""

    exit_code = 130
