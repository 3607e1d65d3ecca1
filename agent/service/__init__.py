"""``stepagent serve``: scheduled unattended tests, operator-approved triggers over an
authenticated HTTP API, and a model catalog for MPC tools.

Nothing below this package imports it: the service uses the run (``agent.run``), never
the reverse.
"""
