"""Provenance: the code, packages and machine a training session and a record keep."""

import json
import os
import pathlib
import subprocess

import torch

from shiftbench.provenance import PACKAGES, PROVENANCE, code_commit, machine, packages, start_session


def test_the_machine_names_what_decides_the_numbers(monkeypatch):
    found = machine()
    assert set(found) == {"cpu", "cpu_capability", "blas", "mkl_cbwr", "processors", "platform"}
    assert all(isinstance(v, str) and v for v in found.values())
    assert found["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert found["processors"] == str(os.cpu_count())
    monkeypatch.setenv("MKL_CBWR", "AVX2")  # the setting that fixes MKL's code path is read, not assumed
    assert machine()["mkl_cbwr"] == "AVX2"
    monkeypatch.delenv("MKL_CBWR")
    assert machine()["mkl_cbwr"] == "unset"


def test_each_session_gets_its_own_numbered_folder_with_its_provenance(tmp_path):
    first, second = start_session(tmp_path / "logs"), start_session(tmp_path / "logs")
    assert (first.name, second.name) == ("0", "1")
    provenance = json.loads((second / PROVENANCE).read_text())
    assert provenance["machine"] == machine() and set(provenance["packages"]) == set(PACKAGES)
    assert provenance["packages"] == packages() and provenance["packages"]["torch"] == torch.__version__
    root = pathlib.Path(__file__).resolve().parents[2]
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=root).stdout.strip()
    assert provenance["code_commit"] == head == code_commit()[0]  # the tests run from a checkout
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]  # written atomically
