"""The daemon's HTTP JSON API (aiohttp): routes, strict body schemas, errors, token, OpenAPI.

Every answer is JSON. An error is ``{"error": "<one sentence>"}`` with the
status that says whose fault it is:

====  ===============================================================
400   the body is not JSON, not an object, has unknown keys or a bad value
401   a token is configured and the request has none or another one
404   no such route or mission; 405 wrong method
413   the body is larger than the limit
422   the goal cannot be flown: off the map, in a building, no path, battery
502   the mission read back from the vehicle differs from the one sent
503   the vehicle link is down, or the autopilot did not answer or refused
500   a bug: the sentence says so, the log has the traceback
====  ===============================================================

Clients never name a file: missions are named by the ids the daemon gives.
The app talks to a `Service` (daemon.py) through the methods listed in
`ServiceProtocol`; it holds no state of its own. The goal body is one table,
`GOAL_BODY` (`schema`): `parse_goal` validates with it and OPENAPI's "Goal"
is made from it.
"""

from __future__ import annotations

import hmac
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol

from aiohttp import web

from ecoflight_companion.checks import MAX_MARGIN_M
from ecoflight_companion.errors import (
    EcoFlightError,
    InputError,
    InsufficientBattery,
    LinkError,
    NoPathError,
    VerificationError,
)
from ecoflight_companion.service.schema import (
    BadRequest,
    Body,
    Choice,
    Field,
    Flag,
    Number,
    OneOf,
    Triple,
    shown,
)
from ecoflight_companion.vehicle.mission import ENDINGS as END_ACTIONS

#: Largest request body accepted, bytes (a goal is well under 200).
MAX_BODY_BYTES = 16 * 1024
#: Largest |x| and |y| of a goal in map metres: no multirotor flies 100 km on a battery,
#: so a farther goal is a typo (the map then says whether a nearer one is on it).
MAX_GOAL_M = 100_000.0
#: Largest |z| of a goal and |alt_rel| of a geodetic one, metres: 10 km is above any
#: ceiling a map may have (maps.SCALAR_RANGES).
MAX_GOAL_HEIGHT_M = 10_000.0
#: Largest speed a client may ask, m/s: above any multirotor's (the profile then holds
#: the plan to its own top speed).
MAX_SPEED_MPS = 150.0
_log = logging.getLogger(__name__)
_MAX_BODY = web.AppKey("max_body_bytes", int)


@dataclass(frozen=True)
class GoalRequest:
    """A validated POST /v1/goals body.

    At most one of goal_m (local ENU metres) and goal_geodetic (lat_deg,
    lon_deg, alt_rel_m above home) is set: a body always has one; neither is
    the daemon's own low-battery return (over home). speed is "auto" or m/s.
    clearance_m and margin_m (metres over roofs, beside walls) are None for
    the daemon's --clearance and --margin.
    """

    goal_m: tuple[float, float, float] | None
    goal_geodetic: tuple[float, float, float] | None
    speed: str | float = "auto"
    end: str = "land"
    start_mission: bool = False
    clearance_m: float | None = None
    margin_m: float | None = None

    def to_json(self) -> dict:
        """The request as it was accepted (written to the state dir)."""
        goal = (list(self.goal_m) if self.goal_m is not None else "home"
                if self.goal_geodetic is None else
                dict(zip(("lat", "lon", "alt_rel"), self.goal_geodetic, strict=True)))
        return {"goal": goal, "speed": self.speed, "end": self.end,
                "start_mission": self.start_mission, "clearance": self.clearance_m,
                "margin": self.margin_m}


_HORIZONTAL_M = Number(-MAX_GOAL_M, MAX_GOAL_M, "metres")
_VERTICAL_M = Number(-MAX_GOAL_HEIGHT_M, MAX_GOAL_HEIGHT_M, "metres")
_GOAL_LOCAL = Triple((("x", _HORIZONTAL_M), ("y", _HORIZONTAL_M), ("z", _VERTICAL_M)),
                     shape="three finite numbers [x, y, z] in metres",
                     description="local ENU metres of the map")
_GOAL_GEODETIC = Triple(
    (("lat", Number(-90.0, 90.0, "degrees")), ("lon", Number(-180.0, 180.0, "degrees")),
     ("alt_rel", Number(-MAX_GOAL_HEIGHT_M, MAX_GOAL_HEIGHT_M, "metres above home"))),
    shape='{"lat", "lon", "alt_rel"} with finite numbers (degrees, metres above home) and '
          "no other keys", as_object=True)

#: The POST /v1/goals body: `parse_goal` validates with it, OPENAPI describes it.
GOAL_BODY = Body((
    Field("goal", OneOf((_GOAL_LOCAL, _GOAL_GEODETIC),
                        phrase='[x, y, z] or {"lat", "lon", "alt_rel"}'), required=True),
    Field("speed", OneOf((Choice(("auto",)),
                          Number(0.0, MAX_SPEED_MPS, "m/s", exclusive_minimum=True))),
          default="auto", description="cruise ground speed, m/s (auto: the energy-best)"),
    Field("end", Choice(END_ACTIONS), default="land",
          description="what the vehicle does at the goal"),
    Field("start_mission", Flag(), default=False,
          description="arm and start the mission once it is verified on the vehicle"),
    # The map bounds both further: the clearance below its ceiling, the margin to half
    # its narrower side (goals.GoalWorkflow checks them against the map it holds: 400 too).
    Field("clearance", Number(0.0, MAX_GOAL_HEIGHT_M, "metres"),
          description="metres over roofs (default the daemon's --clearance; below the map's "
                      "ceiling)"),
    Field("margin", Number(0.0, MAX_MARGIN_M, "metres"),
          description="metres beside walls (default the daemon's --margin; at most half the "
                      "map's narrower side)"),
))


def parse_goal(body: object) -> GoalRequest:
    """Validate a POST /v1/goals body against GOAL_BODY.

    Parameters
    ----------
    body : object
        The decoded JSON: ``{"goal": [x, y, z]}`` or ``{"goal": {"lat": .., "lon": ..,
        "alt_rel": ..}}``, optionally "speed" ("auto" or m/s > 0), "end"
        (land, loiter, rtl), "start_mission" (bool), "clearance" (metres over
        roofs, 0 to MAX_GOAL_HEIGHT_M; the daemon holds it below its map's
        ceiling) and "margin" (metres beside walls, 0 to MAX_MARGIN_M). No other
        keys.

    Returns
    -------
    GoalRequest

    Raises
    ------
    BadRequest
        One sentence naming the key, the value and what was expected.

    Example
    -------
    >>> parse_goal({"goal": [10, 20, 30], "speed": 8}).goal_m
    (10.0, 20.0, 30.0)
    >>> try:
    ...     parse_goal({"goal": {"lat": 91, "lon": 8, "alt_rel": 30}})
    ... except BadRequest as error:
    ...     print(error)
    goal lat 91 must be a number of degrees from -90 to 90.
    """
    values = GOAL_BODY.parse(body)
    local = isinstance(body["goal"], list)
    return GoalRequest(goal_m=values["goal"] if local else None,
                       goal_geodetic=None if local else values["goal"],
                       speed=values["speed"], end=values["end"],
                       start_mission=values["start_mission"],
                       clearance_m=values["clearance"], margin_m=values["margin"])


class ServiceProtocol(Protocol):
    """What the routes need from the service (daemon.Service)."""

    async def submit_goal(self, goal: GoalRequest) -> dict: ...
    def status(self) -> dict: ...
    def missions(self) -> list[dict]: ...
    def mission(self, mission_id: str) -> dict | None: ...
    async def start_mission(self, mission_id: str) -> dict: ...
    async def clear_mission(self) -> dict: ...


def status_for(error: EcoFlightError) -> int:
    """The HTTP status of a named error (see the module docstring)."""
    if isinstance(error, BadRequest):
        return 400
    if isinstance(error, (InputError, NoPathError, InsufficientBattery)):
        return 422
    if isinstance(error, VerificationError):
        return 502
    if isinstance(error, LinkError):
        return 503
    return 500


def error_response(status: int, sentence: str, headers: dict | None = None) -> web.Response:
    return web.json_response({"error": sentence}, status=status, headers=headers)


_HTTP_SENTENCES = {
    404: "no such resource; see /v1/openapi.json for the routes.",
    405: "this method is not allowed here; see /v1/openapi.json.",
}


@web.middleware
async def _errors(request: web.Request, handler: Callable[[web.Request], Awaitable]):
    """Every failure as {"error": sentence} with its status."""
    try:
        return await handler(request)
    except EcoFlightError as error:
        return error_response(status_for(error), str(error))
    except web.HTTPRequestEntityTooLarge:
        return error_response(413, f"the body is larger than the "
                                   f"{request.app[_MAX_BODY]} bytes accepted.")
    except web.HTTPException as error:
        if error.status < 400:
            raise
        return error_response(error.status, _HTTP_SENTENCES.get(error.status, error.reason + "."))
    except Exception:
        _log.exception("internal error on %s %s", request.method, request.path)
        return error_response(500, "internal error in the daemon; its log has the details.")


def _auth(token: str) -> Callable:
    expected = f"Bearer {token}".encode()

    @web.middleware
    async def check(request: web.Request, handler: Callable[[web.Request], Awaitable]):
        # Header bytes that are not UTF-8 arrive as surrogates: encode them back, never fail.
        given = request.headers.get("Authorization", "").encode("utf-8", "surrogateescape")
        # Constant time: the comparison does not say how much of the token was right.
        if not hmac.compare_digest(given, expected):
            return error_response(401, "a valid bearer token is required "
                                       "(header 'Authorization: Bearer <token>').",
                                  {"WWW-Authenticate": "Bearer"})
        return await handler(request)

    return check


async def _json_body(request: web.Request, allow_empty: bool = False) -> object:
    raw = await request.read()  # 413 past client_max_size
    if allow_empty and not raw.strip():
        return {}
    try:
        return json.loads(raw)
    except RecursionError:
        raise BadRequest("the body nests arrays or objects too deeply; a goal is one "
                         "object with a list of three numbers.") from None
    except ValueError as error:
        # Not JSON, not UTF-8, or an integer past Python's 4300-digit conversion limit.
        raise BadRequest(f"the body is not valid JSON ({_cut(str(error))}).") from None


def _cut(text: str, limit: int = 120) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def make_app(service: ServiceProtocol, *, token: str | None = None,
             max_body_bytes: int = MAX_BODY_BYTES) -> web.Application:
    """The aiohttp application serving `service`.

    Parameters
    ----------
    service : ServiceProtocol
    token : str or None
        If given, every request must carry ``Authorization: Bearer <token>``.
    max_body_bytes : int
        Larger bodies are refused with 413.

    Returns
    -------
    aiohttp.web.Application
    """
    middlewares = [_errors] + ([_auth(token)] if token else [])
    app = web.Application(middlewares=middlewares, client_max_size=max_body_bytes)
    app[_MAX_BODY] = max_body_bytes

    async def post_goal(request: web.Request) -> web.Response:
        goal = parse_goal(await _json_body(request))
        return web.json_response(await service.submit_goal(goal))

    async def get_status(request: web.Request) -> web.Response:
        return web.json_response(service.status())

    async def get_missions(request: web.Request) -> web.Response:
        return web.json_response({"missions": service.missions()})

    async def get_mission(request: web.Request) -> web.Response:
        mission = service.mission(request.match_info["id"])
        if mission is None:
            return error_response(404, f"no mission {shown(request.match_info['id'])}; "
                                       "GET /v1/missions lists them.")
        return web.json_response(mission)

    async def post_start(request: web.Request) -> web.Response:
        body = await _json_body(request, allow_empty=True)
        if body != {}:
            raise BadRequest("POST /v1/missions/{id}/start takes no body (or {}).")
        mission_id = request.match_info["id"]
        if service.mission(mission_id) is None:
            return error_response(404, f"no mission {shown(mission_id)}; GET /v1/missions "
                                       "lists them.")
        return web.json_response(await service.start_mission(mission_id))

    async def delete_mission(request: web.Request) -> web.Response:
        return web.json_response(await service.clear_mission())

    async def get_openapi(request: web.Request) -> web.Response:
        return web.json_response(OPENAPI)

    app.add_routes([
        web.post("/v1/goals", post_goal),
        web.get("/v1/status", get_status, allow_head=False),
        web.get("/v1/missions", get_missions, allow_head=False),
        web.get("/v1/missions/{id}", get_mission, allow_head=False),
        web.post("/v1/missions/{id}/start", post_start),
        web.delete("/v1/mission", delete_mission),
        web.get("/v1/openapi.json", get_openapi, allow_head=False),
    ])
    return app


# ---------------------------------------------------------------------------- OpenAPI

def _error(description: str) -> dict:
    return {"description": description,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}


def _json(schema_name: str, description: str) -> dict:
    return {"description": description, "content": {
        "application/json": {"schema": {"$ref": f"#/components/schemas/{schema_name}"}}}}


_COMMON_ERRORS = {"401": _error("No token, or a wrong one (when the daemon has a token)."),
                  "500": _error("A bug in the daemon.")}
_MISSION_ID = {"name": "id", "in": "path", "required": True,
               "schema": {"type": "string", "pattern": "^m[0-9]{6}$"}}

#: The OpenAPI 3 description served at /v1/openapi.json.
OPENAPI: dict = {
    "openapi": "3.0.3",
    "info": {"title": "ecoflight-daemon", "version": "1",
             "description": "Least-energy missions for the vehicle this companion computer "
                            "flies: post a goal, the daemon plans, uploads and verifies."},
    "components": {
        "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
        "schemas": {
            "Error": {"type": "object", "required": ["error"],
                      "properties": {"error": {"type": "string"}}},
            "Goal": GOAL_BODY.openapi(),
            "GoalResult": {"type": "object", "required": ["mission_id", "goal_id", "summary"],
                           "properties": {"mission_id": {"type": "string"},
                                          "goal_id": {"type": "string"},
                                          "started": {"type": "boolean"},
                                          "summary": {"type": "object"}}},
            "Status": {"type": "object",
                       "required": ["link", "vehicle", "battery", "mission", "map"],
                       "properties": {k: {"type": "object"} for k in
                                      ("link", "vehicle", "battery", "mission", "map")}},
            "MissionBrief": {"type": "object", "required": ["id", "status", "goal_id"],
                             "properties": {"id": {"type": "string"},
                                            "status": {"type": "string"},
                                            "goal_id": {"type": "string"},
                                            "summary": {"type": "object"}}},
            "Mission": {"allOf": [{"$ref": "#/components/schemas/MissionBrief"},
                                  {"type": "object", "properties": {
                                      "plan": {"type": "object",
                                               "description": "the QGroundControl .plan file"}}}]},
        },
    },
    "security": [{"bearer": []}],
    "paths": {
        "/v1/goals": {"post": {
            "summary": "Plan to a goal, upload and verify the mission (optionally start it).",
            "requestBody": {"required": True, "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/Goal"}}}},
            "responses": {"200": _json("GoalResult", "Verified on the vehicle."),
                          "400": _error("Malformed body."), "413": _error("Body too large."),
                          "422": _error("Goal off the map, in a building, no path, battery."),
                          "502": _error("The mission read back differs from the one sent."),
                          "503": _error("Vehicle link down, or the autopilot refused."),
                          **_COMMON_ERRORS}}},
        "/v1/status": {"get": {
            "summary": "Link, vehicle, battery, map, current mission and its progress.",
            "responses": {"200": _json("Status", "The daemon's view now."), **_COMMON_ERRORS}}},
        "/v1/missions": {"get": {
            "summary": "Every mission the daemon planned, oldest first.",
            "responses": {"200": {"description": "The missions.", "content": {
                "application/json": {"schema": {"type": "object", "properties": {
                    "missions": {"type": "array", "items": {
                        "$ref": "#/components/schemas/MissionBrief"}}}}}}},
                **_COMMON_ERRORS}}},
        "/v1/missions/{id}": {"get": {
            "summary": "One mission: summary and its .plan file.",
            "parameters": [_MISSION_ID],
            "responses": {"200": _json("Mission", "The mission."),
                          "404": _error("No such mission."), **_COMMON_ERRORS}}},
        "/v1/missions/{id}/start": {"post": {
            "summary": "Arm and start the mission (it must be the one on the vehicle).",
            "parameters": [_MISSION_ID],
            "responses": {"200": _json("MissionBrief", "Started."),
                          "404": _error("No such mission."),
                          "422": _error("Not the mission the vehicle holds."),
                          "503": _error("Vehicle link down or refused."), **_COMMON_ERRORS}}},
        "/v1/mission": {"delete": {
            "summary": "Clear the mission on the vehicle.",
            "responses": {"200": {"description": "Cleared.", "content": {
                "application/json": {"schema": {"type": "object"}}}},
                "503": _error("Vehicle link down or refused."), **_COMMON_ERRORS}}},
        "/v1/openapi.json": {"get": {
            "summary": "This description.",
            "responses": {"200": {"description": "OpenAPI 3 document.", "content": {
                "application/json": {"schema": {"type": "object"}}}}, **_COMMON_ERRORS}}},
    },
}

__all__ = ["make_app", "parse_goal", "GoalRequest", "GOAL_BODY", "BadRequest", "ServiceProtocol",
           "status_for", "OPENAPI", "MAX_BODY_BYTES"]
