"""The ``scheduler`` queue: study steps and the reconcile pass."""
