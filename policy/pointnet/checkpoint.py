"""PointNet++ checkpoints: the weights with everything needed to trust and rebuild them.

A checkpoint is one ``torch.save`` file holding plain data and tensors only (it loads with
``weights_only=True``, so opening one runs no code), written atomically:

- ``format``: :data:`FORMAT`; another version is refused rather than guessed at;
- ``package_version``: the sim-suction version that wrote it;
- ``model_config``: the :class:`PointNetConfig`, name and every field;
- ``cup``: the :class:`CupSpec` the labels were made with (their ball-query radius);
- ``depth_model`` / ``sensing``: the depth sensor the training clouds were seen with;
- ``dataset``: a free description of the training data (scene ids, counts, seeds, ...);
- ``training``: the epoch and step reached and, optionally, the optimizer's state;
- ``state_dict``: the network's weights and BatchNorm statistics, on the CPU.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.pointnet.model import PointNetConfig, PointNetSeg, get_config
from sim.depth_model import check_depth_model, sensing_record
from sim.errors import ConfigError
from sim.files import atomic_write_bytes, json_default
from sim.suction.cup import CupSpec, load_cup

FORMAT = "sim-suction-pointnet/1"
_FORMAT_FAMILY = "sim-suction-pointnet/"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used; the message says why and what to do."""


class CheckpointNotFoundError(CheckpointError):
    """No file at the checkpoint path."""


class CheckpointCorruptError(CheckpointError):
    """The file is not a PointNet checkpoint, or is truncated or damaged."""


class CheckpointVersionError(CheckpointError):
    """A PointNet checkpoint of a format version this code does not read."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint for another network config or cup than the caller expects."""


class CheckpointStateError(CheckpointError):
    """Weights that do not fit the network the checkpoint's config describes."""


@dataclass(frozen=True)
class TrainingState:
    """Where training stood when the checkpoint was written."""

    epoch: int = 0  #: epochs completed
    step: int = 0  #: optimizer steps taken
    #: ``optimizer.state_dict()`` to resume training; None for an inference-only file
    optimizer: dict | None = None


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint; ``model`` is built from ``config``, weights loaded, eval mode."""

    config: PointNetConfig
    cup: CupSpec
    depth_model: str
    dataset: dict
    training: TrainingState
    package_version: str
    model: PointNetSeg = field(repr=False)


def package_version() -> str:
    try:
        return version("sim-suction")
    except PackageNotFoundError:
        return "unknown"


def save_checkpoint(
    path: str | Path,
    model: PointNetSeg,
    cup: CupSpec,
    depth_model: str,
    dataset: dict | None = None,
    training: TrainingState | None = None,
) -> Path:
    """Write ``model`` with its config, ``cup``, ``depth_model`` (one of
    :data:`sim.depth_model.DEPTH_MODELS`), the ``dataset`` description and the
    ``training`` state to ``path`` atomically (a crash leaves any previous file intact).
    Returns the path."""
    path = Path(path)
    if not isinstance(model, PointNetSeg):
        raise ConfigError(
            f"save_checkpoint: model must be a PointNetSeg, got {type(model).__name__}"
        )
    if not isinstance(cup, CupSpec):
        raise ConfigError(f"save_checkpoint: cup must be a CupSpec, got {type(cup).__name__}")
    check_depth_model(depth_model)
    training = training or TrainingState()
    payload = dict(
        format=FORMAT,
        package_version=package_version(),
        model_config=_plain(model.config.to_dict()),
        cup=_plain(cup.to_dict()),
        depth_model=depth_model,
        sensing=_plain(sensing_record(depth_model)),
        dataset=dict(dataset or {}),
        training=dict(
            epoch=int(training.epoch), step=int(training.step), optimizer=training.optimizer
        ),
        state_dict={k: v.detach().cpu() for k, v in model.state_dict().items()},
    )
    _check_plain(payload["dataset"], "dataset")
    _check_plain(payload["training"]["optimizer"], "optimizer state")
    buf = io.BytesIO()
    torch.save(payload, buf)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _plain(record: dict) -> dict:
    """A record of numbers and strings as JSON has them (numpy scalars become floats), so
    it loads with ``weights_only``."""
    return json.loads(json.dumps(record, default=json_default))


_PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def _check_plain(obj: Any, where: str) -> None:
    """Refuse what ``weights_only`` loading would reject later: anything but nested
    dicts, lists and tuples of strings, numbers, booleans, None and tensors."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str | int):
                raise ConfigError(f"save_checkpoint: {where} key {k!r} must be a string or int")
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
    elif not isinstance(obj, _PLAIN) or isinstance(obj, np.generic):  # np.float64 is a float
        raise ConfigError(
            f"save_checkpoint: {where} is a {type(obj).__name__}, which cannot be saved in a "
            "checkpoint; use plain numbers, strings, lists and dicts (str() a path, "
            ".tolist() an array)"
        )


def _as_config(expect: PointNetConfig | str) -> PointNetConfig:
    return get_config(expect) if isinstance(expect, str) else expect


def _as_cup(expect: CupSpec | str) -> CupSpec:
    return expect if isinstance(expect, CupSpec) else load_cup(expect)


def _diff(got: dict, want: dict) -> str:
    keys = [k for k in want if got.get(k) != want[k]] + [k for k in got if k not in want]
    return ", ".join(f"{k}: {got.get(k)!r} (expected {want.get(k)!r})" for k in keys)


def load_checkpoint(
    path: str | Path,
    expect_config: PointNetConfig | str | None = None,
    expect_cup: CupSpec | str | None = None,
) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` and build its network.

    ``expect_config`` (a config or a preset name) and ``expect_cup`` (a cup or a preset
    name), when given, must equal the checkpoint's in every field. Raises a
    :class:`CheckpointError` subclass: missing file, not a checkpoint or truncated, another
    format version, another config or cup than expected, weights that do not fit.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint {path}: no such file; check the path")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (
        RuntimeError,
        EOFError,
        OSError,
        pickle.UnpicklingError,
        zipfile.BadZipFile,
        ValueError,
    ) as e:
        raise CheckpointCorruptError(
            f"checkpoint {path}: unreadable, not a torch checkpoint or truncated "
            f"({type(e).__name__}); re-copy it or retrain"
        ) from None
    if not isinstance(data, dict) or not str(data.get("format", "")).startswith(_FORMAT_FAMILY):
        raise CheckpointCorruptError(
            f"checkpoint {path}: a torch file but not a sim-suction PointNet checkpoint "
            f"(no {FORMAT!r} format tag); give a file written by policy.pointnet.save_checkpoint"
        )
    if data["format"] != FORMAT:
        raise CheckpointVersionError(
            f"checkpoint {path}: format {data['format']!r} (written by sim-suction "
            f"{data.get('package_version', 'unknown')}); this version reads {FORMAT!r}: "
            "use the version that wrote it or retrain"
        )
    missing = [
        k
        for k in ("model_config", "cup", "depth_model", "dataset", "training", "state_dict")
        if k not in data
    ]
    if missing:
        raise CheckpointCorruptError(f"checkpoint {path}: lacks {', '.join(missing)}; retrain")
    try:
        config = PointNetConfig.from_dict(data["model_config"])
        cup = CupSpec(**data["cup"])
    except (ConfigError, TypeError) as e:
        raise CheckpointCorruptError(f"checkpoint {path}: bad config or cup record ({e})") from None
    if expect_config is not None:
        want = _as_config(expect_config)
        if config != want:
            raise CheckpointMismatchError(
                f"checkpoint {path}: network config {config.name!r} differs from the expected "
                f"{want.name!r} ({_diff(config.to_dict(), want.to_dict())}); pass the "
                "checkpoint's config or another checkpoint"
            )
    if expect_cup is not None:
        want_cup = _as_cup(expect_cup)
        if cup != want_cup:
            raise CheckpointMismatchError(
                f"checkpoint {path}: trained for cup {cup.name!r}, expected {want_cup.name!r} "
                f"({_diff(cup.to_dict(), want_cup.to_dict())}); the labels depend on the cup: "
                "use a checkpoint trained for this cup"
            )
    model = PointNetSeg(config)
    try:
        model.load_state_dict(data["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).strip().splitlines()
        raise CheckpointStateError(
            f"checkpoint {path}: weights do not fit network {config.name!r} "
            f"({' '.join(first[:3])[:400]}); the file is damaged or was edited: retrain"
        ) from None
    t: dict[str, Any] = data["training"] if isinstance(data["training"], dict) else {}
    return Checkpoint(
        config=config,
        cup=cup,
        depth_model=str(data["depth_model"]),
        dataset=dict(data["dataset"]),
        training=TrainingState(
            epoch=int(t.get("epoch", 0)), step=int(t.get("step", 0)), optimizer=t.get("optimizer")
        ),
        package_version=str(data.get("package_version", "unknown")),
        model=model.eval(),
    )
