"""A pymavlink-scripted autopilot for tests and demos (see issue 6)."""
