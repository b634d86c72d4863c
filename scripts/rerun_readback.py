#!/usr/bin/env python3
"""Reads a drape Rerun recording back with the official SDK's reader.

Usage: rerun_readback.py FILE.rrd

Prints one JSON object on stdout (used by tests/rerun.rs):

    {
      "application_id": "drape",
      "recordings": 1,
      "static_entities": ["/", "/cloth", ...],
      "temporal_entities": ["/cloth", "/energy/kinetic", ...],
      "timelines": {"/cloth": ["sim_time", "step"], ...},
      "rows": {"/cloth": 37, ...},             # temporal rows per entity
      "steps": {"/cloth": [0, 16, ...], ...},  # `step` of each row, sorted
      "cloth_vertex_counts": [1801, ...],      # vertex positions per /cloth row
      "cloth_normal_counts": [1801, ...],      # vertex normals per /cloth row
      "cloth_triangles": 3456,                 # static triangle indices
      "scalar_sums": {"/energy/total": 12.5, ...}  # Σ of each Scalars entity's values
    }

Exit code 2 with one line on stderr when the file cannot be read.
Needs `rerun-sdk` of the version drape writes (0.36.3) and its `pyarrow`.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict


def list_lengths(column) -> list[int]:
    """Lengths of the per-row lists of a Rerun component column (nulls as 0)."""
    return [0 if v is None else len(v) for v in column.to_pylist()]


def main() -> int:
    if len(sys.argv) != 2:
        print("usage: rerun_readback.py FILE.rrd", file=sys.stderr)
        return 2
    path = sys.argv[1]
    try:
        from rerun.experimental import RrdReader
    except ImportError as e:
        print(f"cannot import the Rerun SDK reader (pip install rerun-sdk==0.36.3): {e}", file=sys.stderr)
        return 2
    try:
        reader = RrdReader(path)
        recordings = reader.recordings()
        chunks = list(reader.stream())
    except Exception as e:  # the bindings raise several types; report any as bad input
        print(f"{path}: cannot read: {e}", file=sys.stderr)
        return 2

    static_entities: set[str] = set()
    timelines: dict[str, set[str]] = defaultdict(set)
    rows: dict[str, int] = defaultdict(int)
    steps: dict[str, list[int]] = defaultdict(list)
    # (step, n_positions, n_normals) per /cloth row, sorted by step below.
    cloth: list[tuple[int, int, int]] = []
    cloth_triangles = None
    scalar_sums: dict[str, float] = defaultdict(float)
    for ch in chunks:
        entity = ch.entity_path
        if entity.startswith("/__"):
            continue  # recording properties, not data
        batch = ch.to_record_batch()
        names = batch.schema.names
        if ch.is_static:
            static_entities.add(entity)
            if entity == "/cloth" and "Mesh3D:triangle_indices" in names:
                cloth_triangles = list_lengths(batch.column("Mesh3D:triangle_indices"))[-1]
            continue
        timelines[entity].update(ch.timeline_names)
        rows[entity] += ch.num_rows
        if "step" in names:
            step_col = batch.column("step").to_pylist()
            steps[entity].extend(step_col)
        if "Scalars:scalars" in names:
            for v in batch.column("Scalars:scalars").to_pylist():
                scalar_sums[entity] += sum(v or [])
        if entity == "/cloth" and "step" in names:
            n_pos = (
                list_lengths(batch.column("Mesh3D:vertex_positions"))
                if "Mesh3D:vertex_positions" in names
                else [0] * ch.num_rows
            )
            n_nrm = (
                list_lengths(batch.column("Mesh3D:vertex_normals"))
                if "Mesh3D:vertex_normals" in names
                else [0] * ch.num_rows
            )
            cloth.extend(zip(step_col, n_pos, n_nrm))

    cloth.sort()
    out = {
        "application_id": recordings[0].application_id if recordings else None,
        "recordings": len(recordings),
        "static_entities": sorted(static_entities),
        "temporal_entities": sorted(rows),
        "timelines": {e: sorted(t) for e, t in sorted(timelines.items())},
        "rows": dict(sorted(rows.items())),
        "steps": {e: sorted(s) for e, s in sorted(steps.items())},
        "cloth_vertex_counts": [c[1] for c in cloth],
        "cloth_normal_counts": [c[2] for c in cloth],
        "cloth_triangles": cloth_triangles,
        "scalar_sums": dict(sorted(scalar_sums.items())),
    }
    json.dump(out, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
