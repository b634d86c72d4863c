#!/usr/bin/env python3
"""Runs an expanded drape sweep on a Ray cluster.

    drape sweep expand SWEEP --out DIR        # writes DIR/manifest.json
    scripts/sweep_ray.py DIR --address ADDR   # one Ray task per variant

Every variant is one `drape run` process, started with DIR as its working
directory and exactly the arguments the manifest lists (the same ones
`drape sweep run` uses), so the result files are the same as a local run's:
DIR/results/ID.json (the run's `--json` report, as printed) or
DIR/results/ID.error.json on failure. Variants whose result exists are
skipped, so an interrupted sweep resumes where it stopped.

Each task declares the CPUs it uses: the variant's thread count, and for a
fluid (parachute) variant `--fluid-cpus` (default: a whole 2-core worker),
so Ray never packs two parachutes onto one worker.

On a real cluster: start Ray on the head (`ray start --head`) and workers
(`ray start --address HEAD:6379`), install the same drape binary on every
node (`--drape` names it; default `drape` on PATH), and make DIR a folder
every node sees at the same path (NFS or another shared file system); then
run this script anywhere with `--address HEAD:6379` (or `auto` on a node).
Without `--address` it starts a local Ray instance with `--local-cpus` CPUs.

Exit status: 0 when every variant has a result, 1 when some failed (each
error is printed and kept in its error file), 2 on bad arguments.
"""

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=pathlib.Path, help="output folder of `drape sweep expand`")
    p.add_argument("--address", help="Ray cluster address (HEAD:6379 or auto); default: a local instance")
    p.add_argument("--drape", default=None, help="drape binary on every node (default: drape on PATH)")
    p.add_argument("--local-cpus", type=int, default=2, help="CPUs of the local instance (no --address)")
    p.add_argument("--fluid-cpus", type=int, default=2, help="CPUs a fluid variant reserves")
    return p.parse_args(argv)


def write_atomic(path: pathlib.Path, data: bytes):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def run_variant(directory: str, drape: str, variant: dict):
    """Runs one variant (inside a Ray task); returns (id, exit, stdout, stderr)."""
    started = time.time()
    proc = subprocess.run([drape, *variant["args"]], cwd=directory, capture_output=True)
    return variant["id"], proc.returncode, proc.stdout, proc.stderr.decode(errors="replace"), time.time() - started


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    directory = args.dir.resolve()
    manifest_path = directory / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as e:
        print(f"error: {manifest_path}: {e} (run `drape sweep expand` first)", file=sys.stderr)
        return 2
    drape = args.drape or shutil.which("drape")
    if not drape:
        print("error: --drape: no drape binary given and none on PATH", file=sys.stderr)
        return 2
    results = directory / "results"
    results.mkdir(exist_ok=True)
    todo = [v for v in manifest["variants"] if not (results / f"{v['id']}.json").is_file()]
    skipped = len(manifest["variants"]) - len(todo)

    import ray  # imported late so that --help and bad arguments need no Ray

    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(num_cpus=args.local_cpus, include_dashboard=False, log_to_driver=False)
    task = ray.remote(run_variant)
    pending = []
    for v in todo:
        cpus = max(int(v.get("threads", 1)), args.fluid_cpus if v.get("fluid") else 1)
        pending.append(task.options(num_cpus=cpus).remote(str(directory), drape, v))
    by_id = {v["id"]: v for v in todo}
    ran, failed = 0, []
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        vid, code, out, err, wall = ray.get(done[0])
        v = by_id[vid]
        error = None
        if code != 0:
            lines = [l for l in err.splitlines() if l.strip()]
            error = lines[-1].strip() if lines else "(no message)"
        else:
            try:
                if not isinstance(json.loads(out), dict):
                    error = "the run printed JSON that is not an object"
            except ValueError as e:
                error = f"the run printed no JSON report: {e}"
        err_path = results / f"{vid}.error.json"
        if error is None:
            write_atomic(results / f"{vid}.json", out)
            if err_path.exists():
                err_path.unlink()
            ran += 1
        else:
            body = {"id": vid, "values": v["values"], "exit": code, "error": error}
            write_atomic(err_path, json.dumps(body, indent=2).encode())
            failed.append((vid, v["values"], error))
        print(f"{ran + len(failed)}/{len(todo)} {vid} ({wall:.1f} s){'' if error is None else ' FAILED'}", file=sys.stderr)
    ray.shutdown()
    for vid, values, error in failed:
        named = ", ".join(f"{k}={val}" for k, val in values.items())
        print(f"failed: {vid} ({named}): {error}", file=sys.stderr)
    print(f"{manifest['sweep']}: ran {ran}, skipped {skipped} (already done), failed {len(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
