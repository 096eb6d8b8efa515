"""What the companion does for an operator: one verified upload, and the daemon.

One upload (ecoflight-upload, and each goal of the daemon):
`upload_request` (what is asked, where the files go), `vehicle_position`
(start and return points over the map, pure), `prepare` (plan -> mission,
pure, runs in a worker process), `upload_flow` (files, backup, upload,
read-back, start), `restore` (nothing lost: an interrupted or failed upload
put right), `upload_result` (what happened).

The daemon (ecoflight-daemon, whose CLI is `cli.daemon`): `daemon.Service`
wires `context` (the shared map, profile and vehicle view), `supervisor`
(the link: reconnects, checks the vehicle's mission), `goals` (the goal
workflow), `flight_watch` (the flight, the battery and the low-battery
return), `worker` (the planning process), `status`, `state` (the state
directory) and `api` (HTTP routes) with `schema` (one table of request fields
that validates and describes them).

This layer holds no physics: it calls maps, energy and planning for numbers
and the vehicle link for I/O.
"""
