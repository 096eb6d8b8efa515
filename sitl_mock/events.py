"""What the simulated vehicle did in one step or on one command: its report to the protocol side."""

from dataclasses import dataclass, field


@dataclass
class Events:
    """What one simulation step (or one command) produced, for the protocol side to report.

    reached: items completed, in order (DO items at once, a LAND on touch-down).
    landing_item: the LAND/RTL item completed by touching down, if any.
    started: items begun (ArduPilot announces each: "Mission: 3 WP").
    current: the mission item now in force, if it changed.
    took_off / landed: the vehicle left the ground, was declared landed by the land
        detector.
    disarmed: why the vehicle disarmed itself ("landed", "preflight"), or None.
    mission_done: the mission ran to its end.

    Example
    -------
    >>> events = Events(reached=[1])
    >>> events.merge(Events(reached=[2], current=3))
    >>> events.reached, events.current
    ([1, 2], 3)
    """

    reached: list[int] = field(default_factory=list)
    landing_item: int | None = None
    started: list[int] = field(default_factory=list)
    current: int | None = None
    took_off: bool = False
    landed: bool = False
    disarmed: str | None = None
    mission_done: bool = False

    def merge(self, other: "Events") -> None:
        """Add what a later part of the same step produced (the mission side of it)."""
        self.reached.extend(other.reached)
        self.started.extend(other.started)
        if other.current is not None:
            self.current = other.current
        self.landing_item = other.landing_item if other.landing_item is not None \
            else self.landing_item
        self.mission_done = self.mission_done or other.mission_done


__all__ = ["Events"]
