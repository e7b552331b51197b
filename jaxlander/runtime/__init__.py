"""A run on the host: the loop (loop.py) and what it drives: slots, episode records, the schedule,
evaluation during training, callbacks, checkpoints, the run directory and its lock, the logs and
trackers, and a study's layout on disk (shards.py)."""
