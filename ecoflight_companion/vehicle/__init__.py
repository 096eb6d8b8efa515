"""The vehicle side: mission items, missions and their files, the record of an upload in
progress, and the MAVSDK link.

`mission_item`, `mission`, `mission_files` and `mission_paths` are pure (items,
their layout, their .plan / .waypoints text, file names); `upload_intent`
writes a small record to disk. Only the link talks to an autopilot: `link`
(connect, telemetry, parameters) over `mavsdk_session` (MAVSDK requests with
timeouts), with its parts `mission_transfer` (``link.missions``) and
`flight_control` (``link.flight``).
"""
