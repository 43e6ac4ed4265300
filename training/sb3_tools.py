"""SB3's own logger and callbacks, set up one way for every trainer (issue 17, item 7).

A user sees the training curves in the tools SB3 users know: the logger writes
``<results>/sb3/<name>/progress.csv`` and, when ``tensorboard`` is installed, TensorBoard event
files beside it (``tensorboard --logdir out/training/sb3`` shows every trainer's runs side by
side); ``CheckpointCallback`` saves ``<results>/checkpoints/<name>_<steps>_steps.zip``;
``EvalCallback`` writes ``<results>/eval/<name>/evaluations.npz`` and ``best_model.zip``. Each
trainer has its own ``name``, so two trainers sharing a results folder (``out/training``) never
write over each other's logs.

Example:
    >>> from pathlib import Path
    >>> folders(Path("out/training"), "coordination")["logger"]
    PosixPath('out/training/sb3/coordination')
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def folders(results: Path, name: str) -> dict[str, Path]:
    """Where the logger, the checkpoints and the evaluations of trainer ``name`` go."""
    return {
        "logger": results / "sb3" / name,
        "checkpoints": results / "checkpoints",
        "eval": results / "eval" / name,
    }


def sb3_logger(results: Path, name: str) -> Any:
    """SB3's logger: CSV always, TensorBoard when ``tensorboard`` is installed (SB3's writer
    needs it; the ``rl`` extra does not bring it). Nothing on stdout: the trainers print their
    own one line per evaluation or episode."""
    from stable_baselines3.common.logger import configure

    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    return configure(str(folders(results, name)["logger"]), formats)


def sb3_callbacks(
    results: Path,
    name: str,
    *,
    every: int,
    eval_env: Any,
    eval_episodes: int,
) -> list[Any]:
    """``CheckpointCallback`` and ``EvalCallback`` (deterministic policy) every ``every``
    callback calls -- SB3 counts one per vector-env step, so a trainer converts its own unit.

    Args:
        eval_env: the vector env to evaluate on (a Monitor'ed one, like the training env).
        eval_episodes: ``n_eval_episodes``: SB3 counts the episodes of every vector slot.
    """
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    where = folders(results, name)
    every = max(1, int(every))
    return [
        CheckpointCallback(save_freq=every, save_path=str(where["checkpoints"]), name_prefix=name),
        EvalCallback(
            eval_env,
            eval_freq=every,
            n_eval_episodes=max(1, int(eval_episodes)),
            deterministic=True,
            log_path=str(where["eval"]),
            best_model_save_path=str(where["eval"]),
            verbose=0,
        ),
    ]
