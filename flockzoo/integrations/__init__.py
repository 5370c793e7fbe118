"""Adapters that plug flockzoo into other MARL libraries.

Each submodule imports its library lazily, when it is imported itself, so `import flockzoo`
never needs them; a missing library raises `ImportError` with the install command.

* [`flockzoo.integrations.benchmarl`][flockzoo.integrations.benchmarl]: a BenchMARL task
  (`FlockzooTask.FLOCKING`) run by BenchMARL's own `benchmarl.experiment.Experiment`
  (docs/benchmarl.md).
"""
