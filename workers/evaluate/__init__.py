"""The evaluator queues: batches run in process, and launched runs with their harvest."""
