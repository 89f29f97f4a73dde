"""Start-up benchmark: what the `estopmotion` command costs before it does any work.

Run from the repository root::

    .venv/bin/python bench/startup.py                   # this tree only
    .venv/bin/python bench/startup.py --baseline 370540e # this tree against the sources of a revision

Each command runs in a fresh interpreter (``-m estopmotion.cli``), best wall time of
``--repeat`` runs, alternating baseline and current so that the machine's load hits both
alike; then once more under ``python -X importtime`` to count the modules imported and the
time of the top-level imports (importtime's own overhead inflates that figure).  The
baseline's ``src/`` is taken with ``git archive`` into a temporary folder.

``--register CASE`` adds the whole ``estopmotion register`` process on a case of
``bench/register.py`` (e.g. ``pcow-5.8k``, issue 16's pair against Fast_RNRR): its files are
written to the temporary folder first; the row also gives the process's CPU seconds (user +
system, best run), less sensitive to a shared machine's load than its wall time.
``--only TEXT`` keeps the commands whose name contains TEXT.
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COMMANDS = {
    "--version": ["--version"],
    "--help": ["--help"],
    "reconstruct --help": ["reconstruct", "--help"],
    "reconstruct missing.toml (an error line)": ["reconstruct", "/nonexistent/character.toml", "--out", "/tmp/x"],
    "register --help (option defaults from the library)": ["register", "--help"],
}
HEAVY = ("numpy", "scipy", "trimesh", "igl", "rich", "dask")


def wall(src: Path, args: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one ``estopmotion ARGS`` process."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "estopmotion.cli", *args], env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode and args[0] == "register" and "--help" not in args:  # a failed run would time nothing
        raise RuntimeError(f"estopmotion {' '.join(args)}: {r.stderr.strip()}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return dt, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def register_files(case: str, folder: Path) -> list[str]:
    """Write ``bench/register.py``'s case ``case`` as OBJ files and a landmark file into ``folder``;
    the ``register`` command line on them."""
    sys.path.insert(0, str(REPO / "bench"))
    import register as bench_register
    from estopmotion.landmarks import save_landmarks

    c = bench_register.CASES[case]()
    bench_register._write_obj(folder / "src.obj", c["Vs"], c["Fs"])
    bench_register._write_obj(folder / "tgt.obj", c["Vt"], c["Ft"])
    save_landmarks(folder / "lm.json", c["li"], target_point=c["lt"])
    return ["register", str(folder / "src.obj"), str(folder / "tgt.obj"), "--landmarks", str(folder / "lm.json"),
            "--out", str(folder / "out.obj"), "--report", str(folder / "report.json"), "-q"]


def importtime(src: Path, args: list[str]) -> tuple[int, float, list[str]]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "estopmotion.cli", *args], env=env,
                       capture_output=True, text=True)
    n, top = 0, 0
    for line in r.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)", line)
        if m:
            n += 1
            top += int(m.group(2)) if len(m.group(3)) == 1 else 0
    heavy = [h for h in HEAVY if re.search(rf"\| +{h}$", r.stderr, re.M)]
    return n, top / 1e6, heavy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=None, help="git revision whose src/ is the baseline")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--register", default=None, help="also time the whole register command on this bench case")
    ap.add_argument("--only", default=None, help="only the commands whose name contains this")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        commands = dict(COMMANDS)
        if args.register:
            commands[f"register {args.register} (the whole registration)"] = register_files(args.register, Path(tmp))
        if args.only:
            commands = {k: v for k, v in commands.items() if args.only in k}
        trees = {"current": REPO / "src"}
        if args.baseline:
            base = Path(tmp) / "base"
            base.mkdir()
            archive = subprocess.run(["git", "-C", str(REPO), "archive", args.baseline, "src"], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
            trees = {f"baseline {args.baseline}": base / "src", **trees}
        print(f"uptime: {os.popen('uptime').read().strip()}; python {sys.version.split()[0]}\n")
        print("| command | tree | wall s (best of %d) | CPU s (best) | modules imported | top-level import s "
              "(-X importtime) | heavy libraries imported |" % args.repeat)
        print("| --- | --- | ---: | ---: | ---: | ---: | --- |")
        for name, cmd in commands.items():
            best = {t: float("inf") for t in trees}
            cpu = dict(best)
            for _ in range(args.repeat):
                for t, src in trees.items():
                    w, c = wall(src, cmd)
                    best[t], cpu[t] = min(best[t], w), min(cpu[t], c)
            for t, src in trees.items():
                n, top, heavy = importtime(src, cmd)
                print(f"| `{name}` | {t} | {best[t]:.3f} | {cpu[t]:.3f} | {n} | {top:.3f} | {', '.join(heavy) or '-'} |",
                      flush=True)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"])
        print(f"\n`python -c pass`: {time.perf_counter() - t0:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
