"""The training engine shared by both steps, and training only: loop, schedule, checkpoints,
torchrun/DDP.

- :mod:`.train`: the loop (``loss_fn(model, batch, ctx)``, the contract), :mod:`.schedule`,
  :mod:`.checkpoint` (what a checkpoint holds), :mod:`.distributed` (torchrun / DDP).
- :mod:`.run`: the run set-up both steps share (seeds, threads, the training frames).
- :mod:`.seg_task` (step 1) and :mod:`.pose_task` (step 2 and Uni6D): what each step plugs in.

Loading a checkpoint for inference is :mod:`uni6d.inference`; evaluating is :mod:`uni6d.evaluation`.
"""

# ``uni6d.engine.train`` is the function once it is imported here; each module's own __all__
# is read by name so the package exports exactly what its modules declare.
from .checkpoint import *  # noqa: F401,F403
from .checkpoint import __all__ as _checkpoint_all
from .distributed import *  # noqa: F401,F403
from .distributed import __all__ as _distributed_all
from .schedule import *  # noqa: F401,F403
from .schedule import __all__ as _schedule_all
from .train import *  # noqa: F401,F403
from .train import __all__ as _train_all

__all__ = [*_train_all, *_schedule_all, *_checkpoint_all, *_distributed_all]
