"""Fixtures of the Python peer checks: the thermoflow binary, a synthetic campaign and a run."""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"


def shared(*parts):
    """A path in the shared reference data beside the repository. Missing, the test is
    skipped with a message saying so, or fails under CI=true (CI always lays it beside the
    clone, so a skip there would hide a check)."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        msg = f"skipped: {p} not present (the shared reference data lies beside the repository)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{p} not present under CI=true", pytrace=False)
        pytest.skip(msg)
    return p


def debian_program(command, package):
    """A program from Debian's packages, installed (as root, with apt-get) when missing; the
    test is skipped with a message naming the package where it cannot be installed."""
    exe = shutil.which(command)
    if exe is None and shutil.which("apt-get") and os.geteuid() == 0:
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        for cmd in (["apt-get", "install", "-y", "-q", package], ["apt-get", "update", "-q"],
                    ["apt-get", "install", "-y", "-q", package]):
            subprocess.run(cmd, env=env, capture_output=True, timeout=900)
            exe = shutil.which(command)
            if exe:
                break
    if exe is None:
        pytest.skip(f"skipped: {command} cannot be installed here (Debian package {package})")
    return exe


def thermoflow(*args, check=True):
    exe = os.environ.get("THERMOFLOW_BIN", str(ROOT / "target" / "debug" / "thermoflow"))
    p = subprocess.run([exe, *map(str, args)], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"thermoflow {' '.join(map(str, args))} failed:\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth") / "campaign"
    thermoflow("synth", "--out", d, "--rooms", 2, "--seed", 5, "--poses", 4, "--points", 6000,
               "--rgb-size", "320x180", "--tir-size", "232x174")
    return d


@pytest.fixture(scope="session")
def run_out(campaign, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    thermoflow("run", campaign, "--out", out, "--workers", 2, "--quiet")
    return out
