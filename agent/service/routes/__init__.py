"""The HTTP API's routes, one module a concern (as FastAPI's full-stack template keeps
them): who the caller is (:mod:`~agent.service.routes.deps`), health, sign-in, plans and
their gate, approvals, runs and STOP, models, schedules, lockouts and users, and the
operator's page. :func:`agent.service.api.create_app` assembles them.

Each module adds its routes to the one API router it is given, rather than making a
router of its own to be included: in FastAPI an included router is one more level that
every request's match walks, a STOP's too.
"""
