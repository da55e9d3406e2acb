"""The controller artefact: everything a trained controller needs, in one directory.

Layout (``run_dir/controller/``)::

    CURRENT                 name of the complete version to load (replaced atomically)
    v-<time>-<id>/
        meta.json           ArtefactMeta: format version, configs, names, versions, provenance
        MANIFEST.json       size and sha256 of every file of the version
        params/             ControllerParams as a plain dict tree (orbax-checkpoint)

Saving writes a new version beside the old one and only then points ``CURRENT`` at it with
an atomic rename, so a crash at any moment leaves the previous artefact loadable. An
existing artefact is replaced only with ``overwrite=True``. Loading needs no training code
and no data; it refuses, with a ``CheckpointError`` naming the problem, a missing or
changed file, another format version, names that differ from the expected ones, and arrays
whose shapes do not match the stored config.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import importlib.metadata
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jexo.errors import CheckpointError
from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig, CPMParams
from jexo.models.ensemble import DEFAULT_MEMBERS, cpm_ensemble_init, fem_ensemble_init
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig, FEMParams
from jexo.models.normalization import (
    ChannelNormalizer,
    RangeScaler,
    identity_channel_normalizer,
    identity_range_scaler,
)
from jexo.names import CHANNELS, FEATURES, MEMORY_CHANNELS, OUTPUTS
from jexo.x2_constants import D_S, K_S, SHANK_LENGTH_M, THIGH_LENGTH_M

# 2: ControllerParams gained feature_sigma_scale and output_sigma_scale (calibration).
FORMAT_VERSION = 2
ARTEFACT_DIR = "controller"
CURRENT_FILE = "CURRENT"
META_FILE = "meta.json"
MANIFEST_FILE = "MANIFEST.json"
PARAMS_DIR = "params"


def _unit_scale(n: int) -> np.ndarray:
    """A read-only float32 vector of ones (an uncalibrated sigma scale; safe to share)."""
    ones = np.ones(n, np.float32)
    ones.flags.writeable = False
    return ones


class ControllerParams(NamedTuple):
    """All arrays of a controller (a pytree; every leaf a float32 array).

    The two sigma scales are beyond the paper: a per-feature / per-output factor fitted on
    the validation users so that the ensemble's Gaussians are calibrated
    (:mod:`jexo.train.calibration`); ones (the default) means the raw ensemble spread.
    """

    fem: FEMParams  # FEM ensemble, leaves (members, 12, ...)
    cpm: CPMParams  # CPM ensemble, leaves (members, 8, ...)
    channel_norm: ChannelNormalizer  # (15,) FEM input standardisation
    feature_scale: RangeScaler  # (12,) features <-> [-1, 1]
    output_scale: RangeScaler  # (8,) joint kinematics <-> [-1, 1]
    sigma_max: jax.Array  # (8,) largest validation std per output, physical units
    k_s: jax.Array  # (4,) stiffness scale per joint, Nm/rad (paper Sec. II-D)
    d_s: jax.Array  # (4,) damping scale per joint, Nm s/rad (paper Sec. II-D)
    # (12,) factor on the FEM ensemble's feature std (applied in the controller step)
    feature_sigma_scale: jax.Array = _unit_scale(len(FEATURES))
    # (8,) factor on the full chain's output std, for reported uncertainty only: K and D use
    # std / sigma_max, and sigma_max is the unscaled std's maximum, so they do not change.
    output_sigma_scale: jax.Array = _unit_scale(len(OUTPUTS))


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def current_versions() -> dict[str, str]:
    """Versions of jexo and the libraries whose numerics the artefact depends on."""
    versions = {}
    for package in ("jexo", "jax", "jaxlib", "flax", "orbax-checkpoint", "numpy"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "unknown"
    return versions


@dataclasses.dataclass(frozen=True)
class ArtefactMeta:
    """What an artefact says about itself (stored as ``meta.json``)."""

    fem: FEMConfig = DEFAULT_FEM_CONFIG
    cpm: CPMConfig = DEFAULT_CPM_CONFIG
    members: int = DEFAULT_MEMBERS
    channels: tuple[str, ...] = CHANNELS
    features: tuple[str, ...] = FEATURES
    outputs: tuple[str, ...] = OUTPUTS
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)  # training data
    thigh_length_m: float = THIGH_LENGTH_M  # leg geometry the features were computed with
    shank_length_m: float = SHANK_LENGTH_M
    # A controller calibrated to one user (jexo.train.calibrate): {"user", "logs", "minutes",
    # "start_s", "end_s", "spans": [[log, start_s, end_s], ...], "method", ...}; the windows
    # of those spans are the calibration's, never test data. None: the cohort controller.
    calibration: dict[str, Any] | None = None
    versions: dict[str, str] = dataclasses.field(default_factory=current_versions)
    created: str = dataclasses.field(default_factory=_now)  # ISO 8601, UTC
    format_version: int = FORMAT_VERSION

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (configs as nested dicts, tuples as lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ArtefactMeta:
        """Inverse of :meth:`to_json`; unknown or malformed fields raise ``CheckpointError``."""
        try:
            data = dict(data)
            data["fem"] = FEMConfig(**data["fem"])
            data["cpm"] = CPMConfig(**data["cpm"])
            for name in ("channels", "features", "outputs"):
                data[name] = tuple(data[name])
            return cls(**data)
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"malformed {META_FILE}: {err}") from None


def init_controller_params(
    key: jax.Array,
    fem_cfg: FEMConfig = DEFAULT_FEM_CONFIG,
    cpm_cfg: CPMConfig = DEFAULT_CPM_CONFIG,
    members: int = DEFAULT_MEMBERS,
) -> ControllerParams:
    """Random-weight controller with identity normalisers (tests and benchmarks).

    sigma_max is 1 in every output's (physical = normalised) unit; K_S, D_S the paper's.
    """
    k_fem, k_cpm = jax.random.split(key)
    return ControllerParams(
        fem=fem_ensemble_init(k_fem, fem_cfg, members, len(FEATURES)),
        cpm=cpm_ensemble_init(k_cpm, cpm_cfg, members, len(OUTPUTS)),
        channel_norm=identity_channel_normalizer(fem_cfg.channels),
        feature_scale=identity_range_scaler(len(FEATURES)),
        output_scale=identity_range_scaler(len(OUTPUTS)),
        sigma_max=jnp.ones((len(OUTPUTS),)),
        k_s=jnp.asarray(K_S, jnp.float32),
        d_s=jnp.asarray(D_S, jnp.float32),
        feature_sigma_scale=jnp.ones((len(FEATURES),)),
        output_sigma_scale=jnp.ones((len(OUTPUTS),)),
    )


def _to_tree(params: ControllerParams) -> dict[str, Any]:
    tree = params._asdict()
    for name in ("channel_norm", "feature_scale", "output_scale"):
        tree[name] = tree[name]._asdict()
    return tree


def _from_tree(tree: dict[str, Any]) -> ControllerParams:
    arrays = jax.tree_util.tree_map(jnp.asarray, tree)
    return ControllerParams(
        **{
            **arrays,
            "channel_norm": ChannelNormalizer(**arrays["channel_norm"]),
            "feature_scale": RangeScaler(**arrays["feature_scale"]),
            "output_scale": RangeScaler(**arrays["output_scale"]),
        }
    )


def _check_names(meta: ArtefactMeta, expected: dict[str, tuple[str, ...]]) -> None:
    for field, names in expected.items():
        stored = getattr(meta, field)
        if tuple(stored) != tuple(names):
            raise CheckpointError(
                f"{field} names differ: artefact has {list(stored)}, expected {list(names)}"
            )
    if len(meta.channels) != meta.fem.channels:
        raise CheckpointError(
            f"{len(meta.channels)} channel names but fem.channels = {meta.fem.channels}"
        )
    if len(meta.features) != meta.cpm.inputs:
        raise CheckpointError(
            f"{len(meta.features)} feature names but cpm.inputs = {meta.cpm.inputs}"
        )


def _check_shapes(tree: dict[str, Any], meta: ArtefactMeta) -> None:
    """Compare a params tree with the shapes and dtypes the meta's config implies."""
    expected = _to_tree(
        jax.eval_shape(
            lambda: init_controller_params(jax.random.PRNGKey(0), meta.fem, meta.cpm,
                                           meta.members)
        )
    )
    want = dict(jax.tree_util.tree_flatten_with_path(expected)[0])
    have = dict(jax.tree_util.tree_flatten_with_path(tree)[0])
    problems = []
    for path in sorted(set(want) | set(have), key=str):
        name = jax.tree_util.keystr(path, simple=True, separator="/")
        if path not in have:
            problems.append(f"{name}: missing")
        elif path not in want:
            problems.append(f"{name}: not part of this config")
        elif (tuple(have[path].shape), have[path].dtype) != (want[path].shape, want[path].dtype):
            problems.append(
                f"{name}: stored {tuple(have[path].shape)} {have[path].dtype}, config "
                f"(members={meta.members}, {meta.fem}, {meta.cpm}) expects "
                f"{want[path].shape} {want[path].dtype}"
            )
    if problems:
        raise CheckpointError("parameters do not match the config: " + "; ".join(problems[:4])
                              + (f"; and {len(problems) - 4} more" if len(problems) > 4 else ""))


def _fsync_write(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable (POSIX; a no-op where directories can't open)."""
    if hasattr(os, "O_DIRECTORY"):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_manifest(version_dir: Path) -> None:
    """Record size and sha256 of every file under ``version_dir`` in its manifest."""
    entries = {}
    for path in sorted(version_dir.rglob("*")):
        if path.is_file() and path.name != MANIFEST_FILE:
            data = path.read_bytes()
            entries[path.relative_to(version_dir).as_posix()] = {
                "size": len(data),
                "sha256": hashlib.sha256(data).hexdigest(),
            }
    _fsync_write(version_dir / MANIFEST_FILE, json.dumps(entries, indent=1))


def _verify_manifest(version_dir: Path) -> None:
    try:
        entries = json.loads((version_dir / MANIFEST_FILE).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"corrupt artefact {version_dir}: {MANIFEST_FILE} missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"corrupt artefact: {MANIFEST_FILE} unreadable ({err})") from None
    for name, entry in entries.items():
        path = version_dir / name
        if not path.is_file():
            raise CheckpointError(f"corrupt artefact {version_dir}: file {name} is missing")
        data = path.read_bytes()
        if len(data) != entry["size"]:
            raise CheckpointError(
                f"corrupt artefact {version_dir}: file {name} has {len(data)} bytes, "
                f"{entry['size']} were saved (truncated or changed)"
            )
        if hashlib.sha256(data).hexdigest() != entry["sha256"]:
            raise CheckpointError(
                f"corrupt artefact {version_dir}: file {name} changed since it was saved "
                "(sha256 mismatch)"
            )


def _artefact_root(run_dir: str | os.PathLike) -> Path:
    """``run_dir/controller``, or ``run_dir`` itself when it is the artefact directory."""
    run_dir = Path(run_dir)
    return run_dir if (run_dir / CURRENT_FILE).exists() else run_dir / ARTEFACT_DIR


def save_artefact(
    run_dir: str | os.PathLike,
    params: ControllerParams,
    meta: ArtefactMeta,
    *,
    overwrite: bool = False,
) -> Path:
    """Save a controller atomically to ``run_dir/controller``; returns the version dir.

    Raises ``CheckpointError`` if an artefact exists there and ``overwrite`` is False, or if
    ``params`` do not match ``meta``'s configs and names.
    """
    import orbax.checkpoint as ocp

    tree = jax.tree_util.tree_map(jnp.asarray, _to_tree(params))
    _check_names(meta, {})
    _check_shapes(tree, meta)
    root = Path(run_dir) / ARTEFACT_DIR
    if (root / CURRENT_FILE).exists() and not overwrite:
        raise CheckpointError(
            f"{root} already holds a controller artefact; pass overwrite=True to replace it"
        )
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S")
    version = f"v-{stamp}-{uuid.uuid4().hex[:8]}"
    staging = root / f".partial-{version}"
    staging.mkdir()
    checkpointer = ocp.StandardCheckpointer()
    try:
        checkpointer.save((staging / PARAMS_DIR).absolute(), tree)
        checkpointer.wait_until_finished()
    finally:
        checkpointer.close()
    _fsync_write(staging / META_FILE, json.dumps(meta.to_json(), indent=1))
    write_manifest(staging)
    os.rename(staging, root / version)
    # The switch: a rename over CURRENT is atomic, so a reader sees the old or the new.
    _fsync_write(root / f".{CURRENT_FILE}.tmp", version)
    _fsync_dir(root)
    os.replace(root / f".{CURRENT_FILE}.tmp", root / CURRENT_FILE)
    _fsync_dir(root)
    for stale in root.iterdir():
        if stale.is_dir() and stale.name != version:
            shutil.rmtree(stale, ignore_errors=True)  # old versions, crashed saves
    return root / version


def load_artefact(
    run_dir: str | os.PathLike,
    *,
    channels: tuple[str, ...] | None = CHANNELS,
    features: tuple[str, ...] = FEATURES,
    outputs: tuple[str, ...] = OUTPUTS,
) -> tuple[ControllerParams, ArtefactMeta]:
    """Restore ``(params, meta)`` from a run directory (or its ``controller`` directory).

    The stored channel/feature/output names must equal the expected ones given here; the
    channels may also be followed by :data:`jexo.names.MEMORY_CHANNELS` (a controller trained
    with the stride memory: the real-time window then appends it). ``channels=None`` accepts
    :data:`jexo.names.CHANNELS` followed by extra constant channels (segment lengths, stride
    memory): the caller then builds windows with ``meta.channels``.
    """
    import orbax.checkpoint as ocp

    root = _artefact_root(run_dir)
    try:
        version = (root / CURRENT_FILE).read_text().strip()
    except FileNotFoundError:
        raise CheckpointError(
            f"no controller artefact in {run_dir} (missing {root / CURRENT_FILE})"
        ) from None
    version_dir = root / version
    if not version_dir.is_dir():
        raise CheckpointError(f"corrupt artefact: {CURRENT_FILE} names {version}, "
                              f"which is not in {root}")
    try:
        raw_meta = json.loads((version_dir / META_FILE).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"corrupt artefact {version_dir}: {META_FILE} missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"corrupt artefact: {META_FILE} unreadable ({err})") from None
    stored_version = raw_meta.get("format_version") if isinstance(raw_meta, dict) else None
    if stored_version != FORMAT_VERSION:
        raise CheckpointError(
            f"artefact {version_dir} has format version {stored_version}; this jexo reads "
            f"format version {FORMAT_VERSION} (re-export it with a matching jexo)"
        )
    _verify_manifest(version_dir)
    meta = ArtefactMeta.from_json(raw_meta)
    if channels is None:
        channels = (*CHANNELS, *meta.channels[len(CHANNELS):])
    elif tuple(meta.channels[-len(MEMORY_CHANNELS):]) == MEMORY_CHANNELS:
        # Trained with the stride memory (jexo.data.stride_memory): the window appends it.
        channels = tuple(channels) + MEMORY_CHANNELS
    _check_names(meta, {"channels": channels, "features": features, "outputs": outputs})
    checkpointer = ocp.StandardCheckpointer()
    try:
        tree = checkpointer.restore((version_dir / PARAMS_DIR).absolute())
    except Exception as err:  # orbax/tensorstore raise many types; name the cause
        raise CheckpointError(f"cannot read parameters in {version_dir}: {err}") from err
    finally:
        checkpointer.close()
    _check_shapes(tree, meta)
    return _from_tree(tree), meta
