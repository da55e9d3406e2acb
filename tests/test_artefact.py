"""The controller artefact: bit-exact round trip, atomic saves, every corruption refused."""

import dataclasses
import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from jexo.errors import CheckpointError
from jexo.models import (
    ArtefactMeta,
    CPMConfig,
    FEMConfig,
    init_controller_params,
    load_artefact,
    save_artefact,
)
from jexo.models import artefact as artefact_module
from jexo.models.artefact import CURRENT_FILE, FORMAT_VERSION, META_FILE, write_manifest
from jexo.names import FEATURES

FEM = FEMConfig(hidden=4, dense=8)
CPM = CPMConfig(widths=(8, 8, 4, 4))
META = ArtefactMeta(fem=FEM, cpm=CPM, members=2, provenance={"data": "synthetic", "seed": 3})


def make_params(seed: int):
    return init_controller_params(jax.random.PRNGKey(seed), FEM, CPM, members=2)


def assert_bit_equal(a, b):
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b, strict=True):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """One saved artefact (read-only for the tests that use it)."""
    run_dir = tmp_path_factory.mktemp("run")
    params = make_params(0)
    save_artefact(run_dir, params, META)
    return run_dir, params


def current_version(run_dir: Path) -> Path:
    root = run_dir / "controller"
    return root / (root / CURRENT_FILE).read_text()


def copy_of(saved, tmp_path) -> Path:
    import shutil

    shutil.copytree(saved[0], tmp_path / "run")
    return tmp_path / "run"


def test_round_trip_is_bit_exact_and_keeps_the_meta(saved):
    run_dir, params = saved
    restored, meta = load_artefact(run_dir)
    assert_bit_equal(restored, params)
    assert meta == META
    assert meta.versions["jax"] == jax.__version__
    # The artefact directory itself loads too.
    assert_bit_equal(load_artefact(run_dir / "controller")[0], params)


def test_existing_artefact_is_replaced_only_with_overwrite(saved, tmp_path):
    run_dir = copy_of(saved, tmp_path)
    old_version = current_version(run_dir)
    with pytest.raises(CheckpointError, match="overwrite=True"):
        save_artefact(run_dir, make_params(1), META)
    assert_bit_equal(load_artefact(run_dir)[0], saved[1])
    save_artefact(run_dir, make_params(1), META, overwrite=True)
    assert_bit_equal(load_artefact(run_dir)[0], make_params(1))
    assert not old_version.exists()  # the replaced version is cleaned up


@pytest.mark.parametrize("crash_in", ["write_manifest", "replace"])
def test_a_crash_mid_save_leaves_the_previous_artefact(saved, tmp_path, monkeypatch, crash_in):
    run_dir = copy_of(saved, tmp_path)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("power cut")

    if crash_in == "replace":  # the very last step: everything written, CURRENT not switched
        monkeypatch.setattr(artefact_module.os, "replace", crash)
    else:
        monkeypatch.setattr(artefact_module, crash_in, crash)
    with pytest.raises(KeyboardInterrupt):
        save_artefact(run_dir, make_params(1), META, overwrite=True)
    monkeypatch.undo()
    assert_bit_equal(load_artefact(run_dir)[0], saved[1])
    save_artefact(run_dir, make_params(1), META, overwrite=True)  # and the next save works
    assert_bit_equal(load_artefact(run_dir)[0], make_params(1))
    assert len([p for p in (run_dir / "controller").iterdir() if p.is_dir()]) == 1


def test_save_refuses_params_that_do_not_match_the_meta(tmp_path):
    wrong = dataclasses.replace(META, fem=dataclasses.replace(FEM, hidden=5))
    with pytest.raises(CheckpointError, match="lstm1"):
        save_artefact(tmp_path, make_params(0), wrong)
    assert not (tmp_path / "controller" / CURRENT_FILE).exists()


def largest_param_file(version_dir: Path) -> Path:
    files = [p for p in (version_dir / "params").rglob("*") if p.is_file()]
    return max(files, key=lambda p: p.stat().st_size)


def truncate(version_dir: Path):
    path = largest_param_file(version_dir)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return f"{path.relative_to(version_dir).as_posix()} has {len(data) // 2} bytes"


def delete(version_dir: Path):
    path = largest_param_file(version_dir)
    os.remove(path)
    return f"{path.relative_to(version_dir).as_posix()} is missing"


def flip_a_byte(version_dir: Path):
    path = largest_param_file(version_dir)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    return "sha256 mismatch"


def edit_meta(version_dir: Path, change) -> None:
    """Edit meta.json and re-sign the manifest: a consistent but wrong artefact."""
    meta = json.loads((version_dir / META_FILE).read_text())
    change(meta)
    (version_dir / META_FILE).write_text(json.dumps(meta))
    write_manifest(version_dir)


def bump_format_version(version_dir: Path):
    edit_meta(version_dir, lambda m: m.update(format_version=m["format_version"] + 1))
    return (f"format version {FORMAT_VERSION + 1}; this jexo reads format version "
            f"{FORMAT_VERSION}")


def downgrade_to_format_1(version_dir: Path):
    """An artefact from before the sigma scales (format 1) is refused, not half-loaded."""
    edit_meta(version_dir, lambda m: m.update(format_version=1))
    return f"format version 1; this jexo reads format version {FORMAT_VERSION}"


def change_hidden_size(version_dir: Path):
    edit_meta(version_dir, lambda m: m["fem"].update(hidden=5))
    return r"fem/lstm1/b: stored \(2, 12, 2, 16\) float32, config .* expects \(2, 12, 2, 20\)"


def change_members(version_dir: Path):
    edit_meta(version_dir, lambda m: m.update(members=3))
    return "do not match the config"


def rename_a_feature(version_dir: Path):
    edit_meta(version_dir, lambda m: m["features"].__setitem__(3, "stride_length_l"))
    return "features names differ"


def delete_meta(version_dir: Path):
    os.remove(version_dir / META_FILE)
    return "meta.json missing"


def garble_meta(version_dir: Path):
    (version_dir / META_FILE).write_text("{not json")
    return "meta.json unreadable"


def delete_manifest(version_dir: Path):
    os.remove(version_dir / "MANIFEST.json")
    return "MANIFEST.json missing"


@pytest.mark.parametrize(
    "corrupt",
    [truncate, delete, flip_a_byte, bump_format_version, downgrade_to_format_1,
     change_hidden_size, change_members,
     rename_a_feature, delete_meta, garble_meta, delete_manifest],
)
def test_each_corruption_is_refused_naming_the_problem(saved, tmp_path, corrupt):
    run_dir = copy_of(saved, tmp_path)
    message = corrupt(current_version(run_dir))
    with pytest.raises(CheckpointError, match=message):
        load_artefact(run_dir)


def test_missing_artefact_and_dangling_current_are_refused(saved, tmp_path):
    with pytest.raises(CheckpointError, match="no controller artefact"):
        load_artefact(tmp_path / "nowhere")
    run_dir = copy_of(saved, tmp_path)
    (run_dir / "controller" / CURRENT_FILE).write_text("v-gone")
    with pytest.raises(CheckpointError, match="names v-gone"):
        load_artefact(run_dir)


def test_expected_names_are_checked(saved):
    reordered = (FEATURES[1], FEATURES[0], *FEATURES[2:])
    with pytest.raises(CheckpointError, match="features names differ"):
        load_artefact(saved[0], features=reordered)
