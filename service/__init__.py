"""windfarm-mfbo's service: the REST API, the database, the scheduler, the one BO loop and
the pure engine (``service/engine``), the evaluators and the broker side of the queues.

The map of its modules is in ``docs/architecture.md``.
"""
