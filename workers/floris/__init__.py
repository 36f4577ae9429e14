"""The ``floris`` queue: batched FLORIS evaluations."""
