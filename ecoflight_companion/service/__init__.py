"""What the companion does for an operator: one verified upload (`pipeline`) and the
long-running daemon (`daemon`, its HTTP `api` and its persisted `state`).

This layer holds no physics: it calls maps, energy and planning for numbers
and the vehicle link for I/O.
"""
