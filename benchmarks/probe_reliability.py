"""The reliability probe of issue 16, re-run from outside the readers and writers: random
mutations of every input format, the cases the issue names, a full disk (ENOSPC) at random
file operations of every writer, kill -9 during `solve --save`, two `solve --save` at once,
extreme valid projects, imports the loader would refuse, and saving through links and onto
read-only files. Prints a markdown table of cases, clear errors, tracebacks and partial files.

    python benchmarks/probe_reliability.py [--cases 320] [--disk-runs 15] [--kills 60] [--rounds 20]
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import io
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from triplet_at.core import atomic  # noqa: E402
from triplet_at.core.project_file import ProjectFileError, content_without_results, load_project, save_project  # noqa: E402
from tests.format_cases import (  # noqa: E402
    MUTATIONS,
    NASTY_TOKENS,
    READERS,
    WRITERS,
    classify,
    make_inputs,
    mutate,
    snapshot,
    stray_temporaries,
)

SAMPLE = ROOT / "resources" / "synthetic" / "synthetic-strip.tat"
ROWS: list[tuple[str, str]] = []


def row(probe: str, result: str) -> None:
    ROWS.append((probe, result))
    print(f"| {probe} | {result} |", flush=True)


def tally(results) -> dict:
    out = {"accepted": 0, "clear": 0, "unclear": 0, "traceback": 0}
    for r in results:
        out[r] += 1
    return out


def probe_readers(cases: int, rng: random.Random, base: Path) -> None:
    results, bad = [], []
    for name, case in READERS.items():
        for _ in range(cases):
            with tempfile.TemporaryDirectory() as tmp:
                d = Path(tmp)
                shutil.copytree(base, d, dirs_exist_ok=True)
                f = d / case.file
                kind, tok = rng.choice(MUTATIONS), rng.choice(NASTY_TOKENS)
                f.write_bytes(mutate(f.read_bytes(), kind, rng.random(), tok, rng.randrange(10_000)))
                res, msg = classify(lambda: case.read(d), path_hint=tmp)
                results.append(res)
                if res in ("unclear", "traceback"):
                    bad.append(f"{name} / {kind}: {msg[:160]}")
    t = tally(results)
    row("malformed input, all readers", f"{len(results)} cases: {t['clear']} clear one-line errors, {t['accepted']} "
        f"accepted (each loads as a project), {t['unclear']} unclear messages, **{t['traceback']} tracebacks**")
    for b in bad[:10]:
        print("   ", b)


def probe_named_cases(base: Path) -> None:
    results = []
    long_cases = [("csv observations", "obs.csv"), ("csv control", "control.csv"), ("photomodeler marks", "marks.txt")]
    for name, file in long_cases:
        for k in range(13):
            with tempfile.TemporaryDirectory() as tmp:
                d = Path(tmp)
                shutil.copytree(base, d, dirs_exist_ok=True)
                f = d / file
                f.write_bytes(mutate(f.read_bytes(), "long_line", k / 13, "a,b" if k % 2 else "x"))
                results.append(classify(lambda: READERS[name].read(d), path_hint=tmp))
    t = tally(r for r, _ in results)
    row("a line longer than 131 072 characters (observations CSV, control CSV, PhotoModeler marks)",
        f"{len(results)} cases: {t['clear']} clear errors, {t['accepted']} accepted, {t['traceback']} tracebacks")
    results = []
    for name in ("csv camera", "photomodeler camera"):
        for k in range(15):
            with tempfile.TemporaryDirectory() as tmp:
                d = Path(tmp)
                shutil.copytree(base, d, dirs_exist_ok=True)
                f = d / "camera.json"
                f.write_bytes(mutate(f.read_bytes(), "deep_json", k / 15, ""))
                results.append(classify(lambda: READERS[name].read(d), path_hint=tmp))
    t = tally(r for r, _ in results)
    row("deeply nested JSON in a camera file (import-csv --camera, PhotoModeler camera=)",
        f"{len(results)} cases: {t['clear']} clear errors naming the file, {t['traceback']} tracebacks")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base, d, dirs_exist_ok=True)
        text = (d / "block.ori").read_text().splitlines()
        f = text[0].split()
        text[0] = " ".join([f[0], "9" * 400] + f[2:])
        (d / "block.ori").write_text("\n".join(text) + "\n")
        kind, msg = classify(lambda: READERS["patb .ori"].read(d), path_hint=tmp)
    row("a PAT-B `.ori` number of 400 digits", f"{kind}: {len(msg)} characters, one line: `{msg[len(tmp):][:110]}`")
    msgs = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base, d, dirs_exist_ok=True)
        (d / "dbat.txt").write_bytes((d / "dbat.txt").read_bytes().replace(b"0.01", b"0.0\xe9", 1))
        msgs.append(classify(lambda: READERS["photomodeler dbat control"].read(d), path_hint=tmp))
        shutil.copytree(base, d, dirs_exist_ok=True)
        (d / "block.con").write_text("A " + "1" * 5000 + " 2 3 3\n")
        msgs.append(classify(lambda: READERS["patb .con"].read(d), path_hint=tmp))
        (d / "block.con").write_text("A 1 2 3 " + "1" * 5000 + "\n")
        msgs.append(classify(lambda: READERS["patb .con"].read(d), path_hint=tmp))
    longest = max(len(m) for _, m in msgs)
    named = sum(1 for k, _ in msgs if k == "clear")
    row("error messages (non-UTF-8 DBAT control file, integers over 4 300 digits)",
        f"{named} of {len(msgs)} name the file (and line); the longest is {longest} characters")


class Faults:
    def __init__(self, fail_at: int, err: int = errno.ENOSPC):
        self.count, self.fail_at, self.err, self.saved = 0, fail_at, err, {}
        for name in ("open", "write", "fsync", "replace", "chmod"):
            real = getattr(type(atomic._ops), name)
            self.saved[name] = real
            setattr(atomic._ops, name, self._wrap(real))

    def _wrap(self, real):
        def op(*args):
            self.count += 1
            if self.count == self.fail_at:
                raise OSError(self.err, os.strerror(self.err))
            return real(atomic._ops, *args)

        return op

    def close(self):
        for name in self.saved:
            delattr(atomic._ops, name)


def probe_full_disk(runs: int, rng: random.Random) -> None:
    partial = stray = tracebacks = 0
    total = 0
    for name, write in WRITERS.items():
        with tempfile.TemporaryDirectory() as ref:
            counter = Faults(0)
            try:
                write(Path(ref))
            finally:
                counter.close()
            n, complete = counter.count, snapshot(Path(ref))
        for k in range(runs):
            total += 1
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp)
                if k % 2:
                    write(folder)
                before = snapshot(folder)
                faults = Faults(rng.randint(1, n))
                try:
                    write(folder)
                except (atomic.OutputError, ProjectFileError):
                    pass
                except Exception:  # noqa: BLE001
                    tracebacks += 1
                finally:
                    faults.close()
                after = snapshot(folder)
                stray += bool(stray_temporaries(folder))
                partial += any(v != before.get(f) and v != complete.get(f) for f, v in after.items()
                               if not f.endswith(".bak") and not f.startswith("."))
    row("full disk, `report`, `export patb/opk/colmap/control-csv/photomodeler`, `solve --export`, project save",
        f"{total} runs: **{partial} with partial output files**, {stray} with temporary files left, "
        f"{tracebacks} tracebacks")
    # solve --save's locked read-modify-write
    from triplet_at.app.cli.guard import store_results

    left = bad = 0
    for k in range(runs * 2):
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / "p.tat"
            shutil.copy(SAMPLE, p)
            loaded = content_without_results(load_project(p))
            before = p.read_bytes()
            faults = Faults(rng.randint(1, 8))
            try:
                store_results(p, loaded, "triplets", {"usable": True, "sigma0": 1.0})
            except ProjectFileError:
                pass
            finally:
                faults.close()
            left += bool(stray_temporaries(Path(tmp)))
            now = p.read_bytes()
            bad += not (now == before or "triplets" in load_project(p).results)
    row("full disk, `solve --save`", f"{runs * 2} runs: project intact in all but {bad}, "
        f"**{left} with temporary files (`.p.tat.*.tmp`) left**")


def _solve_proc(project: Path, method="triplets"):
    return subprocess.Popen([sys.executable, "-m", "triplet_at", "solve", str(project), "--method", method, "--save"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, QT_QPA_PLATFORM="offscreen"))


def probe_kills(kills: int, rng: random.Random) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "p.tat"
        shutil.copy(SAMPLE, p)
        old = load_project(p)
        t0 = time.monotonic()
        _solve_proc(p).wait(120)
        duration = time.monotonic() - t0
        corrupt = mismatch = new = 0
        for k in range(kills):
            shutil.copy(SAMPLE, p)
            proc = _solve_proc(p)
            time.sleep(rng.uniform(0, duration) if k % 2 else rng.uniform(0.8 * duration, 1.1 * duration))
            proc.send_signal(signal.SIGKILL)
            proc.wait(30)
            try:
                now = load_project(p)
            except ProjectFileError:
                corrupt += 1
                continue
            if content_without_results(now) != content_without_results(old):
                mismatch += 1
            new += now.results != old.results
        _solve_proc(p).wait(120)
        left = [f for f in os.listdir(tmp) if f.endswith(".tmp")]
    row("kill -9 at random moments during `solve --save`",
        f"{kills} kills: {corrupt} corrupt, {mismatch} neither old nor new ({kills - new} old, {new} new); "
        f"{len(left)} temporary files after the next save")


def probe_concurrent(rounds: int) -> None:
    lost = 0
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "p.tat"
        for _ in range(rounds):
            shutil.copy(SAMPLE, p)
            a, b = _solve_proc(p, "triplets"), _solve_proc(p, "pairs")
            a.wait(120), b.wait(120)
            lost += not {"triplets", "pairs"} <= set(load_project(p).results)
    row("two `solve --save` at once", f"{rounds} rounds: **{lost} lost a result**")


def _cli(argv) -> tuple[int, str]:
    from triplet_at.app.cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except Exception as exc:  # noqa: BLE001
            return -1, f"traceback {type(exc).__name__}: {exc}"
    return code, err.getvalue().strip()


def probe_extreme() -> None:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        p = load_project(SAMPLE)
        g = next(g for g in p.points.values() if g.role == "control")
        g.sigma_m = (1e200, 1e200, 1e200)
        save_project(p, Path(tmp) / "s.tat")
        out.append(_cli(["solve", str(Path(tmp) / "s.tat"), "--method", "triplets"]))
        p = load_project(SAMPLE)
        p.settings.apply_refraction = True
        p.settings.terrain_height_m = -20.0
        p.settings.flying_height_m = 0.0
        for ph in p.photos:
            ph.approx_eo = None
        save_project(p, Path(tmp) / "r.tat")
        out.append(_cli(["solve", str(Path(tmp) / "r.tat"), "--method", "triplets"]))
    tracebacks = sum(1 for c, _ in out if c == -1)
    row("valid but extreme projects (control sigma 1e200; refraction with flying height 0, terrain -20 m)",
        f"{tracebacks} tracebacks; " + "; ".join(f"exit {c}: `{m.replace('triplet-at: error: ', '')[:90]}`"
                                                 for c, m in out))


def probe_imports(base: Path) -> None:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base, d, dirs_exist_ok=True)
        lines = (d / "dbat.txt").read_text().splitlines()
        (d / "dbat_empty.txt").write_text("\n".join(lines[:1] + [", x, 1, 2, 3"] + lines[1:]) + "\n")
        (d / "dbat_neg.txt").write_text("\n".join(lines[:1] + ["q, x, 1, 2, 3, 0.1, -0.1, 0.1"] + lines[1:]) + "\n")
        for ctl in ("dbat_empty.txt", "dbat_neg.txt"):
            target = d / f"{ctl}.tat"
            code, msg = _cli(["import", "photomodeler", str(d / "marks.txt"), "-o", str(target), "--set",
                              f"camera={d / 'camera.json'}", "--set", f"control={d / ctl}"])
            out.append((code, msg, target.exists()))
        target = d / "patb.tat"
        code, msg = _cli(["import", "patb", str(d / "block"), "-o", str(target), "--set", "sigma_m=-1"])
        out.append((code, msg, target.exists()))
    written = sum(1 for *_, w in out if w)
    row("imports that write a project `info` then refuses (DBAT empty id, DBAT negative sigma, PAT-B sigma_m=-1)",
        f"{written} of {len(out)} wrote a project; " + "; ".join(f"`{m.replace('triplet-at: error: ', '')[-70:]}`"
                                                                 for _, m, _ in out))


def probe_saving() -> None:
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        p = load_project(SAMPLE)
        real = d / "real.tat"
        save_project(p, real)
        (d / "link.tat").symlink_to(real)
        p.name = "via link"
        save_project(p, d / "link.tat")
        notes.append(f"symlink kept, target updated: {(d / 'link.tat').is_symlink() and load_project(real).name == 'via link'}")
        os.chmod(real, 0o444)
        try:
            save_project(p, real)
            notes.append("read-only file overwritten: True")
        except ProjectFileError:
            notes.append("read-only file refused: True")
        os.chmod(real, 0o644)
        orphan = d / f".real.tat.{2 ** 22 + 777}.0123abcd.tmp"
        orphan.write_bytes(b"x" * 5_700_000)
        save_project(p, real)
        notes.append(f"orphan temporary cleaned: {not orphan.exists()}")
    row("saving (symlink, read-only file, orphan temporaries; the GUI's read-only folder and changed-on-disk "
        "cases are tests)", "; ".join(notes))


def probe_limits() -> None:
    """Resource limits on a 2 000-photo block (20 strips of 100): the bundle refused under a memory
    limit it would exceed (the estimate against --max-memory), and stopped by --max-seconds; each one
    line, the project file unchanged."""
    from triplet_at.core.project_file import file_fingerprint
    from triplet_at.core.resources import estimate_memory, size_text
    from triplet_at.core.synthetic_block import make_block

    block, _ = make_block(20, 100, seed=16)
    need = estimate_memory(block.project, "bundle").total_bytes
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "block.tat"
        save_project(block.project, p, keep_backup=False)
        before = file_fingerprint(p)
        t0 = time.monotonic()
        refused = _cli(["solve", str(p), "--method", "bundle", "--save", "--max-memory", f"{int(need / 2)}"])
        t_refused = time.monotonic() - t0
        t0 = time.monotonic()
        stopped = _cli(["solve", str(p), "--method", "bundle", "--save", "--max-seconds", "2"])
        t_stopped = time.monotonic() - t0
        unchanged = file_fingerprint(p) == before
    row(f"2 000-photo block, `solve --method bundle --save --max-memory` half the estimate ({size_text(need)})",
        f"exit {refused[0]} after {t_refused:.1f} s, one line: `{refused[1].replace('triplet-at: error: ', '')[:160]}…`")
    row("2 000-photo block, `solve --method bundle --save --max-seconds 2`",
        f"exit {stopped[0]} after {t_stopped:.1f} s: `{stopped[1].replace('triplet-at: error: ', '')[:110]}`; "
        f"project file unchanged: {unchanged}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=320, help="random mutations per reader")
    ap.add_argument("--disk-runs", type=int, default=15, help="full-disk runs per writer")
    ap.add_argument("--kills", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=20, help="rounds of two concurrent solve --save")
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--only", default="", help="run only this probe (limits)")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    if args.only == "limits":
        print("| probe | result |\n|---|---|")
        probe_limits()
        return 0
    import logging

    logging.disable(logging.WARNING)
    print("| probe | result |\n|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        make_inputs(base)
        probe_readers(args.cases, rng, base)
        probe_named_cases(base)
        probe_full_disk(args.disk_runs, rng)
        probe_extreme()
        probe_imports(base)
        probe_saving()
    probe_kills(args.kills, rng)
    probe_concurrent(args.rounds)
    probe_limits()
    return 0


if __name__ == "__main__":
    sys.exit(main())
