"""Thin Celery workers: each task takes ids, calls a pure function of ``service`` and
persists its result through the one idempotent path (``service.evaluations``).

``evaluate/`` runs any evaluator by its route (batches in process, or launched runs and
their harvest); ``scheduler/`` takes study steps and the reconcile pass. Nothing here knows
an evaluator by name: the registry (``service.evaluators``) says where each one's work goes.
"""
