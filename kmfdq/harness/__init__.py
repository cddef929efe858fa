"""The harness: the only layer that knows both the simulator and the controllers.

It draws trials (``trials``), builds the jitted programs of a batched study (``rollout``), runs them
lane-packed over the devices (``sweep``), collects per-trial results (``results``), checkpoints between
chunks (``checkpoint``), splits a study over several processes (``processes``) and starts loading stored
programs early (``prefetch``).
"""
