"""The actors' networks in plain torch, importable on the base install (no TorchRL).

- `flockzoo.nets.actor`: the shared per-robot MLP actor (`SharedActorNet`), one robot's
  observation -> its action;
- `flockzoo.nets.paper`: the paper's centralized CNN actor (`PaperActor`) and the LeNet-like
  trunk it shares with the centralized critics;
- `flockzoo.nets.residual`: the tuned boids plus a bounded learned correction
  (`ResidualBoidsNet`).

Why a package of their own: [`flockzoo.models`][flockzoo.models] wraps these networks as
TorchRL modules and so imports TensorDict, but a trained or shipped actor
([`flockzoo.pretrained`][flockzoo.pretrained], [`flockzoo.export`][flockzoo.export]) must run
on torch alone. This package imports nothing itself: import the module you need.
"""
