"""Runs CoACD in a child process: CoACD aborts the whole process (a C++ ``std::logic_error``)
on some inputs, and a dataset run must survive that. Usage:
``python -m sim.objects._coacd_worker IN.npz OUT.npz PREPROCESS_MODE``."""

from __future__ import annotations

import json
import sys

import numpy as np


def main() -> None:
    src, dst, mode, kw = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
    import coacd

    coacd.set_log_level("error")
    with np.load(src) as z:
        mesh = coacd.Mesh(z["vertices"], z["faces"])
    parts = coacd.run_coacd(mesh, preprocess_mode=mode, **kw)
    verts = [np.asarray(v, np.float32) for v, _ in parts if len(v) >= 4]
    offsets = np.cumsum([0] + [len(v) for v in verts])
    np.savez(
        dst,
        vertices=np.concatenate(verts) if verts else np.zeros((0, 3), np.float32),
        offsets=offsets,
    )


if __name__ == "__main__":
    main()
