"""One MAVSDK connection to one autopilot, and its requests made safe to await.

`open_session(url)` opens any connection URL MAVSDK takes, waits for an
autopilot's heartbeat and returns a `MavsdkSession`: the MAVSDK plugins of
that autopilot and the few ways every other vehicle module talks through them.
A request (`call`) has a timeout and fails as `LinkError` naming the URL and
what did not arrive; a lost answer (MAVSDK's TIMEOUT after its own retries)
is told from a refusal (`NoAnswer`), so a caller may try again. Messages
MAVSDK's telemetry does not decode are kept as the vehicle sent them
(`watch_message`), and so are its STATUSTEXTs (`status_texts`).

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.exceptions import MavsdkConnectionError, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.cmavsdk_loader import _cmavsdk_lib
from mavsdk.logging import LogLevel, log_subscribe
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from ecoflight_companion.errors import LinkError

#: MAVSDK's wait for each answer before it sends again (its default is 0.5 s). The
#: MAVLink mission protocol's default is 1.5 s; ArduPilot re-requests a missing upload
#: item only once a second, so MAVSDK's five waits must span several of those.
MESSAGE_TIMEOUT_S = 1.0

_FLAVOURS = {Autopilot.PX4: "px4", Autopilot.ARDUPILOT: "ardupilot"}
_log = logging.getLogger(__name__)


class NoAnswer(LinkError):
    """MAVSDK gave a request up as TIMEOUT after its own retries (a lossy link): worth
    trying again, where silence for the caller's whole timeout is not."""


def result_name(error: MavsdkError) -> str:
    """The MAVSDK result name of a failed request (DENIED, TIMEOUT, ...)."""
    result = getattr(error, "result", None)
    return result.name if result is not None else str(error)


def _retrieve_outcome(future: asyncio.Future) -> None:
    """Retrieve the outcome of a request nobody waits for any more (after a timeout),
    so asyncio does not log it as 'never retrieved'."""
    if not future.cancelled():
        future.exception()


class MavsdkSession:
    """An open MAVSDK connection to one autopilot; `open_session` makes one.

    The plugins (``telemetry``, ``mission_raw``, ``action``, ``param``,
    ``mavlink_direct``) are MAVSDK's own; await their requests through `call`.
    ``timeout_s`` is the default wait of every request that is given none.
    """

    def __init__(self, mavsdk: Mavsdk, system, url: str, flavour: str, timeout_s: float):
        self._mavsdk = mavsdk
        self.system = system  # owns the plugins below: kept alive as long as they are
        self.url = url
        self.flavour = flavour
        self.timeout_s = timeout_s
        self.telemetry = TelemetryAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.action = ActionAsync(system)
        self.param = ParamAsync(system)
        self.mavlink_direct = MavlinkDirectAsync(system)
        # (loop time, text) of the autopilot's STATUSTEXTs: the reasons it gives for refusals.
        self._texts: deque[tuple[float, str]] = deque(maxlen=50)
        self._messages: dict[str, dict] = {}  # the last of each watched message, its fields
        self._message_at: dict[str, float] = {}  # loop time each of them last arrived
        self._watches = [asyncio.ensure_future(self._watch_status_texts())]
        # MAVSDK calls still running in executor threads: close() lets them
        # finish (MAVSDK's own retries bound them) before destroying the library
        # they run in.
        self._running: set[asyncio.Future] = set()

    async def close(self) -> None:
        """Wait for MAVSDK calls still in flight, then release MAVSDK."""
        for watch in self._watches:
            watch.cancel()
        await asyncio.gather(*self._watches, return_exceptions=True)
        if self._running:
            await asyncio.wait(self._running, timeout=15.0)
        self._mavsdk.destroy()

    def timeout(self, timeout_s: float | None) -> float:
        """`timeout_s`, or the session's default where it is None."""
        return self.timeout_s if timeout_s is None else timeout_s

    async def call(self, request: Awaitable, what: str, timeout_s: float | None, *,
                   cancel: Callable[[], Awaitable] | None = None,
                   transient: frozenset[str] | set[str] = frozenset({"TIMEOUT"})):
        """Await one MAVSDK request, as LinkError on refusal or timeout.

        On a timeout the request runs on in MAVSDK (its own retries end it);
        `cancel`, if given, asks MAVSDK to stop it at once. A MAVSDK result in
        `transient` (a lost answer, by default) is raised as `NoAnswer`: worth
        another try.
        """
        timeout_s = self.timeout(timeout_s)
        future = asyncio.ensure_future(request)
        self._running.add(future)
        future.add_done_callback(_retrieve_outcome)
        future.add_done_callback(self._running.discard)
        try:
            return await asyncio.wait_for(asyncio.shield(future), timeout_s)
        except TimeoutError:
            if cancel is not None:
                await self.cancel_quietly(cancel)
            raise LinkError(
                f"the autopilot at {self.url} did not answer {what} within {timeout_s:g} s."
            ) from None
        except MavsdkError as error:
            if result_name(error) in transient:
                raise NoAnswer(
                    f"the autopilot at {self.url} did not answer {what} ({result_name(error)})."
                ) from None
            raise LinkError(
                f"the autopilot at {self.url} refused {what} ({result_name(error)})."
            ) from None

    async def cancel_quietly(self, cancel: Callable[[], Awaitable]) -> None:
        """Stop a transfer that timed out; it is over for us either way."""
        try:
            await self.call(cancel(), "the cancel", 2.0)
        except LinkError:
            pass

    async def first_report(
        self,
        stream: AsyncIterator,
        what: str,
        timeout_s: float | None,
        accept: Callable[[object], bool] = lambda value: True,
    ):
        """The first value of a telemetry stream that `accept`s, within the timeout."""
        timeout_s = self.timeout(timeout_s)
        try:
            async with asyncio.timeout(timeout_s):
                async for value in stream:
                    if accept(value):
                        return value
        except TimeoutError:
            raise LinkError(f"no {what} arrived from {self.url} within {timeout_s:g} s.") from None
        finally:
            await stream.aclose()

    async def _addressed(self, message_name: str, fields: dict) -> MavlinkMessage:
        """`message_name` with `fields`, addressed to the autopilot (component 1)."""
        target = await self.system.get_system_id()
        return MavlinkMessage(
            message_name=message_name, system_id=0, component_id=0, target_system_id=target,
            target_component_id=1, fields_json=json.dumps(
                {"target_system": target, "target_component": 1, **fields}))

    async def send_command(self, command: int, what: str, timeout_s: float | None,
                           *params: float) -> bool:
        """Send COMMAND_LONG `command` with `params`; True if the vehicle accepted it."""
        values = {f"param{k}": float(v) for k, v in enumerate((*params, 0, 0, 0, 0, 0, 0, 0)[:7],
                                                              start=1)}
        message = await self._addressed("COMMAND_LONG",
                                        {"command": command, "confirmation": 0, **values})
        try:
            ack = await self.call(self.mavlink_direct.send_command(message), what, timeout_s)
        except LinkError:
            return False
        try:
            return json.loads(ack.fields_json or "{}").get("result") == 0
        except ValueError:
            return False

    async def send_message(self, message_name: str, fields: dict, what: str,
                           timeout_s: float | None) -> None:
        """Send `message_name` with `fields` to the vehicle, which does not answer it.

        Raises
        ------
        LinkError
            MAVSDK could not send it within the timeout.
        """
        message = await self._addressed(message_name, fields)
        await self.call(self.mavlink_direct.send_message(message), what, timeout_s)

    def watch_message(self, message_name: str) -> None:
        """Keep the last `message_name` the vehicle sends (`last_message`) from now on."""
        self._watches.append(asyncio.ensure_future(self._watch_message(message_name)))

    def last_message(self, message_name: str) -> dict | None:
        """The fields of the last watched `message_name` heard, or None before the first."""
        return self._messages.get(message_name)

    def last_message_at(self, message_name: str) -> float | None:
        """The loop time the last watched `message_name` arrived, or None before the first."""
        return self._message_at.get(message_name)

    def status_texts(self, since_s: float = 0.0) -> list[str]:
        """The autopilot's STATUSTEXT messages received since `since_s` (loop time)."""
        return [text for t, text in self._texts if t >= since_s]

    async def _watch_message(self, message_name: str) -> None:
        stream = self.mavlink_direct.subscribe_message(message_name)
        try:
            async for message in stream:
                try:
                    self._messages[message_name] = json.loads(message.fields_json)
                except ValueError:
                    continue
                self._message_at[message_name] = asyncio.get_running_loop().time()
        finally:
            await stream.aclose()

    async def _watch_status_texts(self) -> None:
        stream = self.telemetry.subscribe_status_text()
        try:
            async for status in stream:
                self._texts.append((asyncio.get_running_loop().time(), status.text))
        finally:
            await stream.aclose()


def _log_mavsdk(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    # MAVSDK prints to the console by default; a program here speaks in one
    # sentence, so its chatter goes to logging, below WARNING (silent unless asked).
    _log.log(logging.DEBUG if level <= LogLevel.INFO else logging.INFO, "mavsdk: %s", message)
    return True


def _set_message_timeout(mavsdk: Mavsdk, seconds: float) -> None:
    """Mavsdk::set_timeout_s, which the Python binding does not wrap: MAVSDK's wait for
    each answer (commands, parameters, mission items) before it sends again."""
    try:
        setter = _cmavsdk_lib.mavsdk_set_timeout_s
        setter.argtypes, setter.restype = [ctypes.c_void_p, ctypes.c_double], None
        setter(mavsdk._mavsdk._handle, seconds)
    except AttributeError:  # another binding: keep MAVSDK's default
        _log.info("MAVSDK's message timeout cannot be set; it stays at its default")


async def open_session(url: str, *, timeout_s: float) -> MavsdkSession:
    """Open `url` and wait for an autopilot's heartbeat (see `link.connect`).

    The flavour is "px4" or "ardupilot" from the heartbeat's autopilot type
    ("px4" for a generic MAVLink autopilot: the standard mission protocol
    without a home item).

    Raises
    ------
    LinkError
        If the URL cannot be opened, or no autopilot answers within timeout_s.
    """
    log_subscribe(_log_mavsdk)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    _set_message_timeout(mavsdk, MESSAGE_TIMEOUT_S)
    try:
        await mavsdk.add_any_connection(url)
    except MavsdkConnectionError as error:
        mavsdk.destroy()
        hint = ("expected a MAVSDK URL such as udpin://0.0.0.0:14540, tcpout://HOST:PORT or "
                "serial:///dev/ttyAMA0:921600" if "URL_INVALID" in str(error)
                else "check that the device or port exists and no other program holds it")
        raise LinkError(f"cannot open connection {url!r} ({error}); {hint}.") from None
    system = await mavsdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        mavsdk.destroy()
        raise LinkError(f"no autopilot answered at {url} within {timeout_s:g} s (no heartbeat).")
    flavour = _FLAVOURS.get(await system.autopilot_type(), "px4")
    return MavsdkSession(mavsdk, system, url, flavour, timeout_s)


__all__ = ["MESSAGE_TIMEOUT_S", "MavsdkSession", "NoAnswer", "open_session", "result_name"]
