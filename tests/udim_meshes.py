"""Meshes whose UVs lie in chosen UDIM tiles, for the bake, client and Blender tests."""

from __future__ import annotations

# (tile column, tile row, where the quad's corner sits in space): tiles 1001, 1002, 1011
QUADS = [(0, 0, (0.0, 0.0, 0.0)), (1, 0, (2.0, 0.0, 0.5)), (0, 1, (0.0, 3.0, -1.0))]
LO, HI = 0.15, 0.85  # each quad's UVs inside its tile


def quads_obj(quads=QUADS) -> bytes:
    """Unit squares (x, y in [0, 1] from each one's corner, z constant) whose UVs cover
    [i + LO, i + HI] x [j + LO, j + HI] of tile (i, j), as OBJ."""
    lines, k = [], 0
    for i, j, (x, y, z) in quads:
        for cx, cy in ((0, 0), (1, 0), (1, 1), (0, 1)):
            lines.append(f"v {x + cx} {y + cy} {z}")
            lines.append(f"vt {i + LO + (HI - LO) * cx} {j + LO + (HI - LO) * cy}")
        a, b, c, d = (k + 1, k + 2, k + 3, k + 4)
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}", f"f {a}/{a} {c}/{c} {d}/{d}"]
        k += 4
    return ("\n".join(lines) + "\n").encode()
