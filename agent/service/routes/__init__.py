"""The HTTP API's routes, one module a concern (as FastAPI's full-stack template keeps
them): who the caller is (:mod:`~agent.service.routes.deps`), health, sign-in, plans and
their gate, approvals, runs and STOP, models, schedules, lockouts and users, and the
operator's page. :func:`agent.service.api.create_app` assembles them.
"""
