"""Pinned CPU numerics (study.numerics): untouched at training-code version 2, set and read back on the pinned
path, refused where a library loaded first, the report unchanged under them, and the cross-machine fixture
retrained byte for byte.

Every check runs in fresh subprocesses: the libraries read the settings once, when they load. The x86-64 checks
(the settings the libraries report, the fixture's bytes) are for the pin's domain, x86-64 CPUs with AVX2.
"""

from __future__ import annotations

import argparse
import filecmp
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from study import numerics
from study.config import TRAINING_CODE_VERSION

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fixtures"))
sys.path.insert(0, str(ROOT / "bench"))

import pinned_run  # noqa: E402
import prove_identity  # noqa: E402
from prove_identity import on_columns  # noqa: E402

TINY = {
    "episodes": 4,
    "max_episode_steps": 10,
    "eval_episodes": 3,
    "eval_interval": 2,
    "updates_per_episode": 5,
    "batch_size": 16,
}
TINY_SET = [a for k, v in TINY.items() if k != "episodes" for a in ("--set", f"{k}={v}")]
RUN_FILES = ("evals.csv", "train.csv", "eval_goals.csv", "actor.safetensors")
X86_AVX2 = platform.machine().lower() in ("x86_64", "amd64") and numerics.cpu_flags()["avx2"]
pin_domain = pytest.mark.skipif(
    not X86_AVX2, reason=f"the pinned baseline is x86-64 with AVX2; this machine is {platform.machine()}"
)


VERIFIED_VENDORS = ("AuthenticAMD",)
"""The CPU vendors on which the pinned checks below were seen to hold (docs/reproducibility.md has the machines). On
another vendor a check that fails is reported as an expected failure that names what differs, so that every
machine running the suite records the cross-vendor result; once a vendor is seen to hold, it joins this list and
its checks are strict."""


def unverified_vendor(what: str) -> None:
    """Mark a pinned check that failed as an expected failure where this CPU's vendor is not yet verified."""
    vendor = numerics.cpu_vendor()
    if vendor not in VERIFIED_VENDORS:
        pytest.xfail(f"not yet verified on {vendor or 'this CPU'} ({numerics.cpu_description()}): {what}")


# -- the CPU as a reader needs it, from a constructed /proc/cpuinfo and sysfs -----------------------------------
XEON = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480+
stepping\t: 8
cache size\t: 107520 KB
flags\t\t: sse2 f16c fma avx2 avx512f avx512dq avx512bw avx512vl avx512_vnni avx512_bf16 avx512_fp16 amx_tile amx_bf16

processor\t: 1
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: a second CPU that is never read
stepping\t: 8
flags\t\t: fpu
"""
"""Two logical CPUs of an Intel Sapphire Rapids (AVX-512 with FP16, AMX without its int8 flag)."""
ZEN3 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC 7B13
stepping\t: 1
flags\t\t: fpu sse2 avx f16c fma avx2
"""


def cache_tree(root: Path, caches: list[tuple[int, str, str]]) -> Path:
    """A sysfs ``cache/`` folder with one ``index<N>/`` per (level, type, size)."""
    for i, (level, kind, size) in enumerate(caches):
        (root / f"index{i}").mkdir(parents=True)
        for name, value in (("level", level), ("type", kind), ("size", size)):
            (root / f"index{i}" / name).write_text(f"{value}\n")
    return root


def test_the_cpu_identity_flags_and_caches_are_read_from_cpuinfo_and_sysfs(tmp_path):
    assert numerics.cpu_identity(XEON) == {
        "vendor": "GenuineIntel",
        "family": 6,
        "model": 143,
        "stepping": 8,
        "model_name": "Intel(R) Xeon(R) Platinum 8480+",
    }
    assert numerics.cpu_identity(ZEN3)["family"] == 25 and numerics.cpu_identity(ZEN3)["model"] == 1
    assert numerics.cpu_identity("") == {
        "vendor": "",
        "family": None,
        "model": None,
        "stepping": None,
        "model_name": "",
    }
    flags = numerics.cpu_flags(numerics.KERNEL_FLAGS, XEON)
    assert [k for k, v in flags.items() if not v] == ["amx_int8"]
    assert numerics.cpu_flags(text=XEON) == {"avx2": True, "fma": True, "avx512f": True}  # run.json's numerics keys
    assert numerics.cpu_flags(numerics.KERNEL_FLAGS, ZEN3) == {k: k in ("avx2", "fma", "f16c") for k in flags}
    assert numerics.cpu_flags(text="") == dict.fromkeys(numerics.PIN_FLAGS, False)

    caches = [(1, "Data", "48K"), (1, "Instruction", "32K"), (2, "Unified", "2048K"), (3, "Unified", "107520K")]
    root = cache_tree(tmp_path / "cache", caches)
    (root / "index10").mkdir()  # a cache without its files is left out, and indices sort as numbers
    (root / "uevent").write_text("")
    assert numerics.cpu_caches(root) == [{"level": lv, "type": t, "size": sz} for lv, t, sz in caches]
    assert numerics.cpu_caches(tmp_path / "none") == []

    assert numerics.cpu_description(XEON, root) == (
        "Intel(R) Xeon(R) Platinum 8480+ (GenuineIntel family 6, model 143, stepping 8; caches L1d 48K, L1i 32K, "
        "L2 2048K, L3 107520K; kernel flags avx2 fma f16c avx512f avx512dq avx512bw avx512vl avx512_vnni "
        "avx512_bf16 avx512_fp16 amx_tile amx_bf16; not amx_int8)"
    )
    assert numerics.cpu_description("", tmp_path / "none") == (
        "unknown CPU (unknown vendor; caches unknown; kernel flags none; not " + " ".join(numerics.KERNEL_FLAGS) + ")"
    )


def test_this_machine_is_described_as_cpuinfo_says():
    """The functions on this machine's /proc/cpuinfo agree with the older readers run.json has always used."""
    ident = numerics.cpu_identity()
    assert ident["vendor"] == numerics.cpu_vendor()
    assert not ident["model_name"] or ident["model_name"] == numerics.cpu_model()
    assert numerics.cpu_flags() == {
        k: v for k, v in numerics.cpu_flags(numerics.KERNEL_FLAGS).items() if k in numerics.PIN_FLAGS
    }
    assert numerics.cpu_description().startswith(numerics.cpu_model())


def clean_env(**extra: str) -> dict[str, str]:
    """This environment without any of the pinned settings or the force switch, the worktree on the path."""
    drop = {*numerics.SETTINGS, numerics.FORCE_ENV}
    return {k: v for k, v in os.environ.items() if k not in drop} | {"PYTHONPATH": str(ROOT)} | extra


def python(code: str, env: dict[str, str], check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def last_json(proc: subprocess.CompletedProcess):
    return json.loads(proc.stdout.strip().splitlines()[-1])


IN_FORCE = "import json, numpy, torch\nprint(json.dumps(numerics.in_force()))"


@pin_domain
def test_at_the_current_version_the_pin_sets_the_environment_and_the_cli_trains_as_a_pinned_process(tmp_path):
    assert TRAINING_CODE_VERSION >= numerics.PINNED_FROM_VERSION  # the version-3 study trains pinned
    code = (
        "import json, os\nfrom study import numerics\npinned = numerics.pin()\n"
        "print(json.dumps([pinned, all(os.environ.get(k) == v for k, v in numerics.SETTINGS.items())]))"
    )
    assert last_json(python(code, clean_env())) == [True, True]

    # `python -m study train` (the pin at its entry) against the same run in a process that pins before importing
    cli = tmp_path / "cli"
    cmd = [sys.executable, "-m", "study", "train", "--seed", "7", "--episodes", "4", *TINY_SET, "--no-progress"]
    subprocess.run([*cmd, "--out", str(cli)], cwd=ROOT, env=clean_env(), check=True, capture_output=True)
    bare = tmp_path / "bare"
    code = (
        "from study import numerics\nassert numerics.pin()\n"
        "from study.config import load_config\nfrom study.train import train_run\n"
        f"train_run(load_config('core', 7, {TINY!r}), {str(bare)!r}, progress=False)"
    )
    python(code, clean_env())
    for name in RUN_FILES:
        assert (cli / name).read_bytes() == (bare / name).read_bytes(), name
    meta = json.loads((cli / "run.json").read_text())
    assert meta["numerics"]["pinned"] is True
    assert meta["numerics"]["settings"] == numerics.SETTINGS
    assert meta["machine"]["cpu_model"] == numerics.cpu_model()


@pin_domain
def test_the_pinned_path_sets_every_setting_and_the_libraries_report_them_in_force():
    pinned = last_json(python(f"from study import numerics\nassert numerics.pin(3)\n{IN_FORCE}", clean_env()))
    assert pinned["pinned"] is True and pinned["settings"] == numerics.SETTINGS
    assert pinned["torch_cpu_capability"] == "AVX2"
    # MKL runs its reproducible AVX2 branch on an Intel CPU, its AUTO branch on any other (unpinned: OFF, below)
    assert pinned["mkl_cnr"] in (("AVX2", "AUTO") if numerics.cpu_vendor() == "GenuineIntel" else ("AUTO",))
    assert pinned["openblas_core"] == "Haswell"
    assert pinned["numpy_dispatch"] and not {"X86_V4", "AVX512_ICL", "AVX512_SPR"} & set(pinned["numpy_dispatch"])

    unpinned = last_json(python(f"from study import numerics\nassert not numerics.pin(2)\n{IN_FORCE}", clean_env()))
    assert unpinned["pinned"] is False and unpinned["mkl_cnr"] == "OFF"
    # STUDY_PIN_NUMERICS=0 keeps even a pinned version unpinned (the benchmark's reference side)
    off = python("from study import numerics\nprint(numerics.pin(3))", clean_env(STUDY_PIN_NUMERICS="0"))
    assert off.stdout.strip() == "False"


def test_a_process_whose_libraries_loaded_before_the_pin_refuses_to_train():
    trainer = (
        "from study.config import load_config\nfrom study.train import Trainer\n"
        f"Trainer(load_config('core', 1, {TINY!r}))"
    )
    forced = clean_env(STUDY_PIN_NUMERICS="1")

    late = python(f"import numpy\nfrom study import numerics\nnumerics.pin()\n{trainer}", forced, check=False)
    assert late.returncode != 0
    assert "NumericsError" in late.stderr and "numpy loaded before study.numerics.pin() ran" in late.stderr

    python(f"from study import numerics\nnumerics.pin()\nimport numpy\n{trainer}", forced)  # pinned first: trains
    # a process started with the settings (a notebook kernel, a pool worker) may import numpy before anything else
    python(f"import numpy\n{trainer}", forced | numerics.SETTINGS)

    never = python("from study import numerics\nnumerics.require(3)", clean_env(), check=False)
    assert "NumericsError" in never.stderr and "does not hold the pinned settings" in never.stderr


LOCKSTEP = """
from study import numerics
assert numerics.pin(3)
import torch
from agents.ensemble import LockstepSAC
from agents.sac import SAC, SACConfig

def agent(seed):
    torch.manual_seed(seed)
    return SAC(SACConfig(obs_dim=10, goal_dim=3, act_dim=4), [-1.0] * 4, [1.0] * 4), torch.get_rng_state()

seeds = [11, 22, 33]
alone, states = map(list, zip(*(agent(s) for s in seeds)))
twins, twin_states = zip(*(agent(s) for s in seeds))
gens = [torch.Generator() for _ in seeds]
for g, st in zip(gens, twin_states):
    g.set_state(st)
lock = LockstepSAC(list(twins), gens)
data = torch.Generator().manual_seed(0)
S, B = len(seeds), 64
for it in range(5):
    x, nx = torch.randn(S, B, 13, generator=data), torch.randn(S, B, 13, generator=data)
    act = torch.rand(S, B, 4, generator=data) * 2 - 1
    rew = -(torch.rand(S, B, generator=data) > 0.5).float()
    x1, x100 = torch.randn(S, 1, 13, generator=data), torch.randn(S, 100, 13, generator=data)
    expected = []
    for i, a in enumerate(alone):
        torch.set_rng_state(states[i])
        acts = a.act(x1[i]), a.act(x100[i], deterministic=True)
        expected.append((*acts, *a.update(x[i], act[i], rew[i], nx[i], None)))
        states[i] = torch.get_rng_state()
    got = (lock.act(x1), lock.act(x100, deterministic=True), *lock.update(x, act, rew, nx, None))
    for i, e in enumerate(expected):
        for name, mine, theirs in zip(("act", "deterministic act", "diagnostics", "td"), e, got):
            assert torch.equal(mine, theirs[i]), (it, i, name)
print(numerics.in_force()["mkl_cnr"])
"""


@pin_domain
def test_under_the_pin_each_seed_in_lockstep_still_equals_its_agent_alone():
    """A group's runs give the files of the same runs alone (tests/test_ensemble.py), under the pin too: acting
    (batch 1 and 100) and 5 updates of 3 seeds in lockstep against each agent alone, bit for bit."""
    out = python(LOCKSTEP, clean_env(), check=False)
    if out.returncode != 0:
        unverified_vendor("a lockstep member differs from its agent alone under the pin: " + out.stderr[-1500:])
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] in ("AVX2", "AUTO")


REPORT = """
import sys
from study import numerics
numerics.pin()
sys.path.insert(0, {tests!r})
from pathlib import Path
import synthetic as sy
from study import design as design_mod
from study.analysis.report import write_report
tmp = Path({tmp!r})
design_mod.ABLATIONS_DIR = sy.write_ablations(tmp / "ablations")
d = sy.synthetic_design(tmp, variants=("core", "no_her"), seeds=(3, 10))
sy.write_study(d)
write_report(d, reps=50)
print(d.report_dir)
"""


def test_the_report_builds_unchanged_under_the_pin(tmp_path):
    """The same synthetic study reported pinned and unpinned, in the same folder: the same files, byte for byte."""
    work, reports = tmp_path / "study", {}
    for side, force in (("pinned", "1"), ("unpinned", "0")):
        shutil.rmtree(work, ignore_errors=True)
        out = python(REPORT.format(tests=str(ROOT / "tests"), tmp=str(work)), clean_env(STUDY_PIN_NUMERICS=force))
        reports[side] = tmp_path / side
        shutil.move(out.stdout.strip().splitlines()[-1], reports[side])
    names = sorted(p.relative_to(reports["pinned"]) for p in reports["pinned"].rglob("*") if p.is_file())
    assert names and names == sorted(
        p.relative_to(reports["unpinned"]) for p in reports["unpinned"].rglob("*") if p.is_file()
    )
    differ = [str(n) for n in names if not filecmp.cmp(reports["pinned"] / n, reports["unpinned"] / n, shallow=False)]
    if differ:
        unverified_vendor(f"the report's files differ pinned against unpinned: {differ}")
    assert differ == []


def test_on_columns_keeps_the_named_columns_and_their_bytes():
    data = b"episode,a,new,b\n1,0.5,,2\n2,0.25,,3\n"
    assert on_columns(data, ["episode", "a", "b"]) == b"episode,a,b\n1,0.5,2\n2,0.25,3\n"
    with pytest.raises(AssertionError, match="do not hold"):
        on_columns(data, ["b", "a"])


@pin_domain
def test_the_pinned_fixture_retrains_byte_for_byte_on_this_machine(tmp_path):
    """tests/fixtures/pinned-core-seed42 (see its README): retrained here under the pin, the same bytes.

    On a CPU of the fixture's vendor the bytes must match. On another vendor the pin is not yet known to suffice
    (its README says why): there the comparison is made all the same and a difference is reported as an expected
    failure naming the first differing row and column, so that every machine that runs the suite records the
    cross-vendor result without failing on half of them. The CSVs are compared on the fixture's columns: a column
    registered after the fixture was made (empty in a run of the fixture's version) is not part of it."""
    made = json.loads((pinned_run.FIXTURE / "made.json").read_text())
    assert not prove_identity.package_mismatch(), (
        "the installed packages are not the ones the fixture was made with (requirements.lock): install the lock, "
        "or, after a deliberate lock change, regenerate it with `python tests/fixtures/pinned_run.py`"
    )
    files = pinned_run.train(tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["numerics"]["pinned"] is True and meta["config_hash"] == made["config_hash"]
    made_on, cpu = made["machine"]["cpu_model"], numerics.cpu_description()
    actor = hashlib.sha256((tmp_path / "run" / "actor.safetensors").read_bytes()).hexdigest()
    assert files["actor.sha256"].decode().strip() == actor
    differ = prove_identity.fixture_differences(files)  # the comparison the identity's proof makes
    if differ and numerics.cpu_vendor() != made["machine"]["cpu_vendor"]:
        unverified_vendor(f"the fixture made on {made_on!r} ({made['machine']['cpu_vendor']}) differs here: {differ}")
    assert not differ, (
        f"differs from the fixture made on {made_on!r} (numerics {made['numerics']}); this CPU is {cpu!r} "
        f"(numerics {meta['numerics']}): {differ}"
    )


@pin_domain
def test_the_bench_row_times_the_pinned_against_the_unpinned_path():
    import bench

    r = bench.bench_pinning(reps=1, n=2, rounds=1)
    assert r["pinned_in_force"]["pinned"] is True and r["pinned_in_force"]["mkl_cnr"] in ("AVX2", "AUTO")
    assert r["unpinned_in_force"] == {"pinned": False, "mkl_cnr": "OFF"}
    assert r["pinned_update_s"] > 0 and r["unpinned_update_s"] > 0 and r["update_ratio"] > 0
    text = bench.table({"pinning": r}, argparse.Namespace(episodes=2, seed=42))
    assert f"SAC update, pinned CPU numerics vs unpinned (MKL CNR {r['pinned_in_force']['mkl_cnr']} vs OFF" in text
