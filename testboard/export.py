"""Files to print and simulate a testboard: STL (mm) for the printer, one GLB (m) for the
twin, a drawing with the print instructions, the tag sheet at print scale, and a JSON
description for people and logs (code always rebuilds a board with ``make_testboard``)."""

from __future__ import annotations

import io
import json
import textwrap
from pathlib import Path

import numpy as np
import trimesh

from calibration.boards import board_extent, board_image
from sim.errors import ConfigError
from sim.files import atomic_write_bytes, atomic_write_text, check_output_dir, json_default
from testboard.board import Testboard

FORMAT = "sim-suction-testboard/1"
TAG_DPI = 300.0  #: resolution of tags.png; print it at 100 % scale
_M_PER_INCH = 0.0254
_UNITLESS = ("count", "through")  #: cell params that are not lengths


def print_instructions(board: Testboard) -> list[str]:
    """The print and set-up steps for ``board``, one line each."""
    a3 = [c for c in board.cells if c.kind == "hole" and dict(c.params).get("through")]
    vent = (
        f" and keep the vent channel's exit (under cell {a3[0].label}, at x = "
        f"{a3[0].center[0] * 1e3:.1f} mm) open"
        if a3
        else ""
    )
    sheet = board.tag_sheet
    t = board.tags.tags[0].size
    fine = {
        "c1": board.cell("c1").param("amplitude") * 1e3,
        "b2": board.cell("b2").param("height") * 1e3,
        "a2": board.cell("a2").param("width") * 1e3,
    }
    base = "Base: print top face up, underside on the bed"
    if a3:
        base += f" (the underside vent channel bridges {a3[0].param('vent_width') * 1e3:.1f} mm)"
    return [
        "Material PLA (1240 kg/m^3); 0.4 mm nozzle; 0.1 mm layers, 0.2 mm at most (finest "
        f"features: c1 texture {fine['c1']:.2f} mm deep, b2 cap {fine['b2']:.2f} mm high, a2 "
        f"groove {fine['a2']:.2f} mm wide).",
        "Infill 100 % so that the tops are flat and stiff under the cup's push; no supports.",
        base + ".",
        "Loose parts: print each flat on its largest face; deburr the edges that meet.",
        f"Tape the board to the table at its four corners{vent}.",
        "Place the loose parts as drawn (dashed): d1's blocks touching, d2's "
        f"{board.cell('d2').param('gap') * 1e3:.1f} mm apart, f2's plate on its block.",
        f"Print tags.png at 100 % ({TAG_DPI:g} dpi): its black squares must measure "
        f"{t * 1e3:.1f} mm. Cut it out ({(sheet[2] - sheet[0]) * 1e3:.1f} x "
        f"{(sheet[3] - sheet[1]) * 1e3:.1f} mm) and glue it flat on the strip as drawn, "
        "the picture's top edge toward the board's back edge (y high).",
        "Write the cell labels on the border next to the cells with a fine marker.",
    ]


def export_testboard(board: Testboard, out: Path, overwrite: bool = False) -> dict:
    """Write ``board``'s files into the folder ``out`` (created if needed).

    ``testboard_<cup>.stl`` (the base) and ``<part>.stl`` per loose part, in millimetres;
    ``twin_<cup>.glb``: every part in metres, board frame (z up, not glTF's y up), one node
    per part; ``drawing.png``: top view, labels, dimensions and print instructions;
    ``tags.png``: the tag sheet at :data:`TAG_DPI`; ``tags.yaml``: the tag board file for
    ``calibration``; ``testboard.json``: the description. Every file is written
    atomically; an existing one is refused (:class:`ConfigError`) unless ``overwrite``.
    Returns a summary: files, ``size_mm`` (x, y and height of the base), parts, mass_kg.
    """
    out = check_output_dir(Path(out))
    parts = board.parts()
    cup = board.cup.name
    names = {
        "board": f"testboard_{cup}.stl",
        **{p.name: f"{p.name}.stl" for p in parts if p.loose},
    }
    files = [
        *names.values(),
        f"twin_{cup}.glb",
        "drawing.png",
        "tags.png",
        "tags.yaml",
        "testboard.json",
    ]
    existing = [f for f in files if (out / f).exists()]
    if existing and not overwrite:
        raise ConfigError(
            f"{out}: {', '.join(existing)} already exist; pass overwrite=True (--overwrite) "
            "to replace them, or choose another folder"
        )
    out.mkdir(parents=True, exist_ok=True)

    for p in parts:
        mm = p.mesh.copy()
        mm.apply_scale(1000.0)  # STL has no units: slicers read millimetres
        atomic_write_bytes(out / names[p.name], mm.export(file_type="stl"))
    scene = trimesh.Scene()
    for p in parts:
        scene.add_geometry(p.mesh, node_name=p.name, geom_name=p.name)
    atomic_write_bytes(out / f"twin_{cup}.glb", scene.export(file_type="glb"))

    ppm = TAG_DPI / _M_PER_INCH
    atomic_write_bytes(out / "tags.png", _tag_sheet_png(board, ppm))
    atomic_write_text(out / "tags.yaml", board.tags.to_yaml())
    mass = board.mass()
    atomic_write_bytes(out / "drawing.png", _drawing_png(board, parts, mass))

    base = parts[0].mesh
    size_mm = [board.size[0] * 1e3, board.size[1] * 1e3, float(base.bounds[1, 2]) * 1e3]
    doc = _description(board, parts, mass, names, size_mm)
    doc["files"] = files
    atomic_write_text(out / "testboard.json", json.dumps(doc, indent=2, default=json_default))
    sheet = board.tag_sheet
    return {
        "out": str(out),
        "cup": cup,
        "files": [str(out / f) for f in files],
        "size_mm": size_mm,
        "parts": len(parts),
        "mass_kg": float(sum(mass.values())),
        "tag_ids": board.tags.ids.tolist(),
        "tag_sheet_mm": [(sheet[2] - sheet[0]) * 1e3, (sheet[3] - sheet[1]) * 1e3],
        "tag_dpi": TAG_DPI,
    }


def _description(board: Testboard, parts, mass: dict, names: dict, size_mm: list) -> dict:
    return {
        "format": FORMAT,
        "units": "m",
        "frame": (
            "board frame: origin at a corner of the base's underside on the table, x along "
            "the long edge, y along the short one, z up; the table is z = 0"
        ),
        "cup": board.cup.to_dict(),
        "size": list(board.size),
        "size_mm": size_mm,
        "top_z": board.top_z,
        "cells": [
            {
                "label": c.label,
                "kind": c.kind,
                "center": list(c.center),
                "size": c.size,
                "rect": list(c.rect),
                "params": dict(c.params),
                "expected": c.expected,
                "top_z": c.top_z,
            }
            for c in board.cells
        ],
        "parts": [
            {
                "name": p.name,
                "file": names[p.name],
                "cell": p.cell,
                "loose": p.loose,
                "bounds": p.mesh.bounds,
                "mass_kg": mass[p.name],
            }
            for p in parts
        ],
        "tags": {
            "family": board.tags.family,
            "ids": board.tags.ids,
            "size": board.tags.tags[0].size,
            "centers_in_tag_frame": [list(t.center) for t in board.tags.tags],
            "board_T_tags": board.board_T_tags,
            "sheet_rect": list(board.tag_sheet),
            "sheet_margin": board.tag_sheet_margin,
            "picture": {"file": "tags.png", "dpi": TAG_DPI},
            "board_file": "tags.yaml",
        },
        "print": print_instructions(board),
    }


def _tag_sheet_png(board: Testboard, px_per_m: float) -> bytes:
    """The sheet picture with a grey cut line around it and its size written below."""
    from PIL import Image, ImageDraw, ImageFont

    sheet = board_image(board.tags, px_per_m, board.tag_sheet_margin)
    x0, y0, x1, y1 = board_extent(board.tags, board.tag_sheet_margin, px_per_m)
    h, w = sheet.shape
    pad = int(round(0.005 * px_per_m))  # 5 mm around the cut line
    font_px = max(12, int(round(0.003 * px_per_m)))  # 3 mm letters
    lines = [
        f"Testboard tag sheet for {board.cup.name}: {(x1 - x0) * 1e3:.1f} x "
        f"{(y1 - y0) * 1e3:.1f} mm at {TAG_DPI:g} dpi. Print at 100 % scale (no fit to page);",
        f"the black squares must measure {board.tags.tags[0].size * 1e3:.1f} mm. "
        f"{board.tags.family} ids {', '.join(map(str, board.tags.ids))}. Cut along the grey "
        "line; this edge of the sheet goes toward the board's front cells.",
    ]
    canvas = Image.new("L", (w + 2 * pad, h + 2 * pad + len(lines) * int(font_px * 1.4) + pad), 255)
    canvas.paste(Image.fromarray(sheet), (pad, pad))
    draw = ImageDraw.Draw(canvas)
    draw.rectangle([pad - 2, pad - 2, pad + w + 1, pad + h + 1], outline=160, width=2)
    font = ImageFont.load_default(size=font_px)
    for k, line in enumerate(lines):
        draw.text((pad, h + 2 * pad + k * int(font_px * 1.4)), line, fill=0, font=font)
    buf = io.BytesIO()
    canvas.save(buf, format="PNG", dpi=(TAG_DPI, TAG_DPI))
    return buf.getvalue()


def _drawing_png(board: Testboard, parts, mass: dict) -> bytes:
    """Top view in millimetres: outline, cells, features, loose parts, tag sheet,
    dimensions and the print instructions."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    X, Y = (v * 1e3 for v in board.size)
    fig = Figure(figsize=(14, 11.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.05, 0.3, 0.9, 0.66))
    ax.set_aspect("equal")
    ax.add_patch(Rectangle((0, 0), X, Y, fill=False, lw=2))
    colours = {"seal": "tab:green", "leak": "tab:red", None: "tab:gray"}
    for c in board.cells:
        x0, y0, x1, y1 = (v * 1e3 for v in c.rect)
        cx, cy = (v * 1e3 for v in c.center)
        p = {k: v if k in _UNITLESS else v * 1e3 for k, v in c.params}
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1))
        if c.kind == "groove":
            ax.add_patch(Rectangle((cx - p["width"] / 2, y0), p["width"], y1 - y0, color="0.6"))
        elif c.kind == "hole" or (c.kind == "protrusion"):
            ax.add_patch(Circle((cx, cy), p["diameter"] / 2, color="0.4"))
        elif c.kind == "concave":
            if "rim_radius" in p:
                ax.add_patch(Circle((cx, cy), p["rim_radius"], color="0.85"))
            else:
                hw = p["half_width"]
                ax.add_patch(Rectangle((cx - hw, y0), 2 * hw, y1 - y0, color="0.85"))
        elif c.kind == "rough":
            e = p["extent"]
            ax.add_patch(
                Rectangle((cx - e / 2, cy - e / 2), e, e, fill=False, hatch="xx", lw=0, ec="0.7")
            )
        if c.kind == "hole" and p.get("through"):
            vw = p["vent_width"]
            ax.add_patch(Rectangle((cx - vw / 2, 0), vw, cy + vw / 2, fill=False, ls=":", lw=1))
            ax.text(cx + vw, 1.5, "vent (underside)", fontsize=6)
        box = dict(fc="w", ec="none", pad=0.5)
        ax.text(x0 + 1.5, y1 - 1.5, c.label, fontsize=12, weight="bold", va="top", bbox=box)
        ax.text(
            x0 + 1.5,
            y0 + 1.5,
            f"{c.kind}\n{c.expected or 'n/k'}",
            fontsize=7,
            color=colours[c.expected],
            bbox=box,
        )
    for part in parts:
        if not part.loose:
            continue
        (bx0, by0, _), (bx1, by1, bz1) = part.mesh.bounds * 1e3
        ax.add_patch(
            Rectangle((bx0, by0), bx1 - bx0, by1 - by0, fill=False, ls="--", lw=1, color="tab:blue")
        )
        ax.text(bx0 + 0.8, (by0 + by1) / 2, part.name, fontsize=6, color="tab:blue", rotation=90)
    sx0, sy0, sx1, sy1 = (v * 1e3 for v in board.tag_sheet)
    ax.add_patch(Rectangle((sx0, sy0), sx1 - sx0, sy1 - sy0, fill=False, lw=1, ls="-."))
    T = board.board_T_tags
    for t in board.tags.tags:
        c = (T[:3, :3] @ np.array([*t.center, 0.0]) + T[:3, 3])[:2] * 1e3
        s = t.size * 1e3
        ax.add_patch(Rectangle((c[0] - s / 2, c[1] - s / 2), s, s, color="k"))
        ax.text(c[0], c[1], f"id {t.id}", color="w", ha="center", va="center", fontsize=10)
    ax.text(sx0, sy1 + 1, "tag sheet (tags.png), top edge this way", fontsize=7)
    ax.annotate("", (0, -6), (X, -6), arrowprops=dict(arrowstyle="<->"))
    ax.text(X / 2, -9, f"{X:.2f} mm (x)", ha="center", va="top")
    ax.annotate("", (X + 6, 0), (X + 6, Y), arrowprops=dict(arrowstyle="<->"))
    ax.text(X + 9, Y / 2, f"{Y:.2f} mm (y)", rotation=90, va="center")
    ax.text(0, -2, "origin", fontsize=7, va="top")
    ax.set_xlim(-8, X + 16)
    ax.set_ylim(-16, Y + 6)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    r = board.cup.radius * 1e3
    ax.set_title(
        f"Sim-Suction seal testboard for {board.cup.name} (lip radius {r:g} mm): top view, "
        f"1 cell = {board.cells[0].size * 1e3:.2f} mm, base top at {board.top_z * 1e3:.2f} mm"
    )
    txt = fig.add_axes((0.05, 0.01, 0.9, 0.24))
    txt.axis("off")
    total = sum(mass.values())
    lines = [
        "Print instructions",
        *(
            textwrap.fill(line, 130, initial_indent="  - ", subsequent_indent="    ")
            for line in print_instructions(board)
        ),
        "",
        f"Mass (solid PLA): base {mass['board'] * 1e3:.0f} g, loose parts "
        f"{(total - mass['board']) * 1e3:.0f} g, total {total * 1e3:.0f} g.",
        "Verdict by construction (cup at the centre, vertical approach): green seal, red "
        "leak, grey not known",
        "(n/k, not counted). Dashed blue: loose parts; dotted: underside vent.",
    ]
    txt.text(0, 1, "\n".join(lines), va="top", fontsize=9, family="monospace")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
