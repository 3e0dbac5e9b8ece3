# ruff: noqa: B023, E501 -- a script: each hook runs within its own loop iteration
"""The fault table of docs/stress.md (issue 14): inject a fault, resume, compare.

Not a test (a script, about 2 minutes): ``python tests/stress/fault_table.py`` prints the
table's rows. Disk-full faults raise OSError(ENOSPC) from the checkpoint writer at the
first checkpoint, mid-punching and mid-heating; SIGTERM is raised in process at three
clean points; SIGKILL is sent to a ``demfem run`` child after three lines of its log. Each
run is resumed and compared with the straight run of the same case. Run it on a quiet
tree: a kernel edited between the straight run and the resumed one makes them differ.
"""

import errno
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, "/work/main/tests")
sys.path.insert(0, "/work/main")
import checkpoint_runs
from checkpoint_runs import SMALL, assert_same_run, small_case, start_run

import dem.run.checkpoint as ck
from dem.io.state import read_state_arrays
from dem.run import Simulation, guards

root = Path(tempfile.mkdtemp(prefix="faults-"))
straight = checkpoint_runs.straight()


def same(resumed):
    try:
        assert_same_run(straight, resumed)
        return "bitwise equal"
    except AssertionError as e:
        return f"DIFFERS ({str(e)[:80]})"


def resume(path):
    r = Simulation.resume(path)
    r.run()
    r.run_dir.close()
    return r


rows = []
# disk full at a checkpoint: at the first (start), mid-punching, mid-heating
for label, when in [
    ("disk full at the first checkpoint", lambda s: True),
    (
        "disk full at a checkpoint mid-punching (step 150)",
        lambda s: s.where[1:] == ("punching", 50),
    ),
    (
        "disk full at a checkpoint mid-heating (frozen step 3)",
        lambda s: s.where[1:] == ("heating (frozen)", 3),
    ),
]:
    path = root / f"full{len(rows)}"
    sim = start_run(small_case(), path)
    real = ck.save
    armed = {"on": False}

    def hook(s, when=when):
        if when(s) and not armed["on"]:
            armed["on"] = True
            s.write_checkpoint = lambda *a, **k: (_ for _ in ()).throw(
                OSError(
                    errno.ENOSPC, "No space left on device", str(path / "state" / "checkpoint.h5")
                )
            )
            s.write_checkpoint()

    if label.endswith("first checkpoint"):
        orig = ck.save
        ck.save = lambda *a, **k: (_ for _ in ()).throw(
            OSError(errno.ENOSPC, "No space left on device", str(path / "state" / "checkpoint.h5"))
        )
    else:
        sim.add_observer(
            SimpleNamespace(
                on_clean_point=lambda s: (
                    s.write_checkpoint() if s.where[1:] == ("punching", 10) else None
                )
            )
        )
        sim.add_observer(SimpleNamespace(on_clean_point=hook))
    try:
        sim.run()
        did = "ran to the end (!)"
    except guards.WriteError as e:
        did = f"WriteError: {str(e)[:90]}"
    except BaseException as e:
        did = f"{type(e).__name__}: {str(e)[:90]}"
    sim.run_dir.close()
    if label.endswith("first checkpoint"):
        ck.save = orig
        res = (
            "nothing to resume (no checkpoint yet): rerun"
            if not (path / "state" / "checkpoint.h5").exists()
            else same(resume(path))
        )
    else:
        res = same(resume(path))
    rows.append((label, did, res))
    print(rows[-1], flush=True)
# read-only directory mid-run
path = root / "ro"
sim = start_run(small_case(), path)


def ro(s):
    if s.where[1:] == ("punching", 40):
        s.write_checkpoint()
        os.chmod(path / "state", 0o555)
        os.chmod(path / "vtk", 0o555)


sim.add_observer(SimpleNamespace(on_clean_point=ro))
try:
    sim.run()
    did = "ran to the end"
except BaseException as e:
    did = f"{type(e).__name__}: {str(e)[:90]}"
sim.run_dir.close()
os.chmod(path / "state", 0o755)
os.chmod(path / "vtk", 0o755)
rows.append(
    ("read-only state/ and vtk/ mid-punching (root: chmod does not bind)", did, same(resume(path)))
)
print(rows[-1], flush=True)
# SIGTERM at three moments (in process)
for label, at in [
    ("SIGTERM at the start (entering deposition)", ("deposition", None)),
    ("SIGTERM mid-punching (60 steps in)", ("punching", 60)),
    ("SIGTERM mid-heating (frozen step 4)", ("heating (frozen)", 4)),
]:
    path = root / f"term{len(rows)}"
    sim = start_run(small_case(), path)
    sent = []

    def term(s, at=at):
        ok = (s.where[0] == at[0] and s.where[1] is None) if at[1] is None else s.where[1:] == at
        if ok and not sent:
            sent.append(1)
            signal.raise_signal(signal.SIGTERM)

    sim.add_observer(SimpleNamespace(on_clean_point=term))
    try:
        sim.run()
        did = "ran to the end (!)"
    except KeyboardInterrupt:
        did = f"stopped at the next clean point, stopped_by {sim.stopped_by.name}, interrupted.h5 {'written' if (path / 'state' / 'interrupted.h5').exists() else 'MISSING'}"
    sim.run_dir.close()
    rows.append((label, did, same(resume(path))))
    print(rows[-1], flush=True)
# SIGKILL at three moments (subprocess)
demfem = "/work/main/.venv/bin/demfem"
sets = [a for o in SMALL for a in ("--set", o)] + [
    "--set",
    "run.checkpoint_every=0.2",
    "--set",
    "run.progress_interval=0.1",
]
straight_dir = root / "kstraight"
subprocess.run(
    [demfem, "run", "punch_2d", "--out", str(straight_dir), *sets], capture_output=True, check=True
)
ref = read_state_arrays(straight_dir / "state" / "checkpoint.h5")
for label, marker in [
    ("SIGKILL at the start", "punch placed"),
    ("SIGKILL mid-punching", "punching:"),
    ("SIGKILL mid-heating", "heating (frozen):"),
]:
    out = root / f"kill{len(rows)}"
    child = subprocess.Popen(
        [demfem, "run", "punch_2d", "--out", str(out), *sets],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    t = time.monotonic()
    while child.poll() is None and time.monotonic() - t < 300:
        if (out / "run.log").exists() and marker in (out / "run.log").read_text():
            break
        time.sleep(0.05)
    child.send_signal(signal.SIGKILL)
    child.wait()
    tmps = list((out / "state").glob(".*.tmp")) + list((out / "vtk").glob(".*.tmp"))
    done = subprocess.run(
        [demfem, "run", str(out / "case.toml"), "--resume", str(out)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        res = f"resume exit {done.returncode}: {done.stderr.strip().splitlines()[-1][:90]}"
    else:
        got = read_state_arrays(out / "state" / "checkpoint.h5")
        keys = [k for k in ref if not k.startswith("extra/")]
        ok = all(
            np.array_equal(np.asarray(ref[k]), np.asarray(got[k]))
            for k in keys
            if np.asarray(ref[k]).dtype != object
        )
        csv = (straight_dir / "heat.csv").read_bytes() == (out / "heat.csv").read_bytes()
        left = list((out / "state").glob(".*.tmp"))
        res = (
            "bitwise equal" if ok and csv else f"DIFFERS (scene {ok}, heat.csv {csv})"
        ) + f"; {len(tmps)} .tmp left by the kill, {len(left)} after resume"
    rows.append((label + f" (after '{marker}' in run.log)", "killed (exit -9)", res))
    print(rows[-1], flush=True)
print("\n| fault | what the run did | --resume |\n|---|---|---|")
for r in rows:
    print("| " + " | ".join(r) + " |")
