"""Checkpoints: tensors only (a pickle payload is refused without running), every flipped byte detected."""

import hashlib
import io
import json
import os
import pathlib

import numpy as np
import pytest
import torch

from baselines.checkpoint import CheckpointError, checkpoint_status, load_checkpoint, save_checkpoint


class Payload:
    """Unpickling this creates ``path``: the harmless stand-in for code a crafted checkpoint would run."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.path),))


def plant_payload(manifest: pathlib.Path, marker: pathlib.Path) -> None:
    """Replace a checkpoint's state by a pickle that runs code, with a manifest that matches it (as an attacker
    who can write the run directory would)."""
    buffer = io.BytesIO()
    torch.save({"actor": Payload(str(marker))}, buffer)
    data = buffer.getvalue()
    body = json.loads(manifest.read_text())
    (manifest.parent / body["file"]).write_bytes(data)
    body.pop("manifest_sha256")
    body.update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    canonical = json.dumps(body, indent=1, sort_keys=True) + "\n"
    body["manifest_sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    manifest.write_text(json.dumps(body, indent=1, sort_keys=True) + "\n")


def test_a_state_round_trips_with_its_status_and_numpy_arrays_come_back_as_tensors(tmp_path):
    rng = np.random.default_rng(0)
    state = {
        "weights": {"w": torch.arange(6.0).reshape(2, 3)},
        "buffer": rng.normal(size=(4, 2)).astype(np.float32),
        "rng": rng.bit_generator.state,  # 128-bit integers
        "snapshots": [(1, {"w": torch.ones(2)})],
        "count": np.int64(7),
        "none": None,
    }
    manifest = save_checkpoint(tmp_path / "latest", state, iteration=7, finished=False)
    assert manifest == tmp_path / "latest.json"
    assert checkpoint_status(tmp_path / "latest") == {"iteration": 7, "finished": False}
    loaded = load_checkpoint(tmp_path / "latest.json")
    assert torch.equal(loaded["weights"]["w"], state["weights"]["w"])
    assert isinstance(loaded["buffer"], torch.Tensor) and np.array_equal(loaded["buffer"].numpy(), state["buffer"])
    assert loaded["rng"] == state["rng"] and loaded["count"] == 7 and loaded["none"] is None
    assert loaded["snapshots"][0][0] == 1 and torch.equal(loaded["snapshots"][0][1]["w"], torch.ones(2))
    assert checkpoint_status(tmp_path / "missing") is None


def test_a_new_save_replaces_the_old_and_a_crash_before_the_manifest_leaves_the_old_one(tmp_path, monkeypatch):
    save_checkpoint(tmp_path / "c", {"x": torch.zeros(1)}, step=1)
    save_checkpoint(tmp_path / "c", {"x": torch.ones(1)}, step=2)
    assert len(list(tmp_path.glob("c.*.pt"))) == 1 and checkpoint_status(tmp_path / "c") == {"step": 2}
    import baselines.checkpoint as checkpoint

    real = checkpoint.atomic_write

    def die_at_the_manifest(path, write, overwrite=True):
        if pathlib.Path(path).suffix == ".json":
            raise KeyboardInterrupt  # killed after the state file, before the manifest
        return real(path, write, overwrite)

    monkeypatch.setattr(checkpoint, "atomic_write", die_at_the_manifest)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "c", {"x": torch.full((1,), 3.0)}, step=3)
    monkeypatch.undo()
    assert checkpoint_status(tmp_path / "c") == {"step": 2} and load_checkpoint(tmp_path / "c")["x"].item() == 1.0


def test_a_pickle_payload_is_refused_without_running_it(tmp_path):
    manifest = save_checkpoint(tmp_path / "c", {"actor": {"w": torch.zeros(2)}})
    marker = tmp_path / "pwned"
    plant_payload(manifest, marker)
    with pytest.raises(CheckpointError, match="holds more than tensors and plain containers"):
        load_checkpoint(manifest)
    assert not marker.exists()
    (state_file,) = tmp_path.glob("c.*.pt")
    torch.load(state_file, weights_only=False)  # the positive control: a plain unpickling runs the payload
    assert marker.exists()


def test_every_flipped_byte_of_the_state_file_or_the_manifest_is_refused(tmp_path):
    manifest = save_checkpoint(tmp_path / "c", {"w": torch.arange(4.0), "n": 3, "rate": 1.5e-5}, step=3, t=0.25)
    (state_file,) = tmp_path.glob("c.*.pt")
    cases = 0
    for path in (state_file, manifest):
        original = path.read_bytes()
        for i in range(len(original)):
            for bit in (0, 5):  # a low and a high bit of every byte (e.g. "e" <-> "E" in 1.5e-05)
                damaged = bytearray(original)
                damaged[i] ^= 1 << bit
                path.write_bytes(bytes(damaged))
                with pytest.raises(CheckpointError, match="damaged|corrupt|format|names"):
                    load_checkpoint(manifest)
                cases += 1
        path.write_bytes(original)
    assert cases > 2 * 1000 and load_checkpoint(manifest)["n"] == 3  # and the undamaged one still loads


def test_a_missing_or_truncated_state_file_names_the_file_and_what_to_do(tmp_path):
    manifest = save_checkpoint(tmp_path / "c", {"w": torch.zeros(3)})
    (state_file,) = tmp_path.glob("c.*.pt")
    state_file.write_bytes(state_file.read_bytes()[: os.path.getsize(state_file) // 2])
    with pytest.raises(CheckpointError, match=rf"{state_file.name} is corrupt .*delete the directory"):
        load_checkpoint(manifest)
    state_file.unlink()
    with pytest.raises(CheckpointError, match=rf"{state_file.name} cannot be read"):
        load_checkpoint(manifest)
    manifest.write_text("[]")
    with pytest.raises(CheckpointError, match="manifest .* is damaged"):
        load_checkpoint(manifest)


@pytest.fixture(scope="module")
def run_and_family(tmp_path_factory):
    """A finished smoke RL2 run and a DiAMetR family trained from it."""
    from baselines.runs import train_run
    from diametr.build import train_family

    root = tmp_path_factory.mktemp("trusted")
    train_run("PointNav-OOS", root / "rl2", seed=0, budget="smoke", progress=False)
    train_family("PointNav-OOS", root / "rl2", root / "family", budget="smoke", progress=False)
    return root / "rl2", root / "family"


def _copy(src: pathlib.Path, dst: pathlib.Path) -> pathlib.Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_a_crafted_run_checkpoint_is_refused_by_scoring_resuming_and_as_a_familys_rl2_run(
    run_and_family, tmp_path, capsys
):
    from shiftbench_app.cli import main

    run = _copy(run_and_family[0], tmp_path / "crafted")
    marker = tmp_path / "pwned"
    plant_payload(run / "checkpoints" / "latest.json", marker)
    commands = {
        "score": ["score", str(run), "--results", str(tmp_path / "results"), "--splits", "test-0"],
        "resume": ["train", "rl2", "PointNav-OOS", "--out", str(run), "--resume"],
        "--rl2": ["train", "diametr", "PointNav-OOS", "--rl2", str(run), "--out", str(tmp_path / "f")],
    }
    for name, argv in commands.items():
        assert main(argv) == 2, name
        err = capsys.readouterr().err
        assert "holds more than tensors and plain containers" in err and "Traceback" not in err, name
    assert not marker.exists() and not (tmp_path / "results").exists()


def test_a_crafted_member_or_task_model_is_refused_by_adapt_and_by_resume(run_and_family, tmp_path, capsys):
    from diametr.build import train_family
    from diametr.family import FamilyError, member_dir
    from shiftbench_app.cli import main

    marker = tmp_path / "pwned"
    family = _copy(run_and_family[1], tmp_path / "member")
    plant_payload(member_dir(family, 0.4) / "actor.json", marker)
    assert main(["adapt", str(family), "--split", "test-0", "--results", str(tmp_path / "results")]) == 2
    assert "holds more than tensors" in capsys.readouterr().err
    family = _copy(run_and_family[1], tmp_path / "task-model")
    plant_payload(family / "task_model.json", marker)
    (family / "family.json").unlink()  # a resume that has members left to train reads the task model
    for path in member_dir(family, 0.4).glob("*"):
        if path.name != "logs":
            path.unlink()
    with pytest.raises(FamilyError, match="holds more than tensors"):
        train_family("PointNav-OOS", run_and_family[0], family, budget="smoke", resume=True, progress=False)
    assert not marker.exists()
