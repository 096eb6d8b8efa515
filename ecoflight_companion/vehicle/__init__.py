"""The vehicle side: mission items, mission files, the record of an upload in progress, and the MAVSDK link.

`mission` and `mission_files` are pure (items and their .plan / .waypoints
text); `upload_intent` writes a small record to disk; `link` is the only
module that talks to an autopilot.
"""
