"""Text and image pictures of the grid and chain domains, for ``render_mode="ansi"`` /
``"rgb_array"`` of :class:`~brl_envs.BRLTabularEnv` (numpy only, no drawing dependencies).

A :class:`CellLayout` places every state of a domain on a cell of a ``width × height`` board:
grid domains use the prior's ``coords`` (several states may share a cell, e.g. Dearden's maze,
whose states are cell × flags), the BBRL grid its ``row·5 + col`` numbering, a chain is a row
of cells and a double loop two rows joined at state 0. Cells no state occupies are walls.
"""
from __future__ import annotations

import numpy as np

__all__ = ["CellLayout", "layout_for", "RENDERABLE_DOMAINS", "ansi_picture", "rgb_picture"]

_CHAINS = ("chain", "riverswim", "generalised_chain")
_LOOPS = ("double_loop", "generalised_double_loop")
_COORD_GRIDS = ("grid5", "grid10", "dearden_maze", "russell_norvig", "varibad_gridworld")
#: domains with a picture (the others support ``render_mode=None`` only)
RENDERABLE_DOMAINS = (*_CHAINS, *_LOOPS, *_COORD_GRIDS, "bbrl_grid")

#: y grows upwards in these domains' coordinates (the others number rows downwards)
_Y_UP = ("grid5", "grid10", "russell_norvig", "varibad_gridworld")

_COLOURS = {
    "floor": (235, 235, 235),
    "wall": (60, 60, 60),
    "G": (80, 200, 80),      # goal / rewarding cell
    "+": (80, 200, 80),      # positive terminal
    "-": (220, 80, 80),      # negative terminal
    "T": (200, 160, 60),     # other terminal
    "$": (240, 200, 40),     # flag
    "agent": (40, 90, 220),
    "grid": (150, 150, 150),
}


class CellLayout:
    """Where each state is drawn. ``cell_x[s], cell_y[s]`` are board columns / rows (row 0 at
    the top); ``marks`` maps a cell ``(col, row)`` to a one-character label."""

    def __init__(self, cell_x, cell_y, width: int, height: int, marks: dict | None = None,
                 coord_origin=None, y_up: bool = False):
        self.cell_x = np.asarray(cell_x, dtype=np.int64)
        self.cell_y = np.asarray(cell_y, dtype=np.int64)
        self.width, self.height = int(width), int(height)
        self.marks = dict(marks or {})
        self.free = np.zeros((self.height, self.width), dtype=bool)
        self.free[self.cell_y, self.cell_x] = True
        self._origin = coord_origin  # (min x, min y) of the prior's coords, for coords observations
        self._y_up = y_up

    def cell_of_state(self, state: int) -> tuple[int, int]:
        return int(self.cell_x[state]), int(self.cell_y[state])

    def cell_of_coords(self, xy) -> tuple[int, int]:
        """The cell of an ``(x, y)`` observation (``observation_mode="coords"``)."""
        x0, y0 = self._origin
        col = int(round(float(xy[0]) - x0))
        r = int(round(float(xy[1]) - y0))
        return col, (self.height - 1 - r) if self._y_up else r


def _from_xy(xy: np.ndarray, y_up: bool, marks_by_state: dict | None = None) -> CellLayout:
    xy = np.rint(np.asarray(xy, dtype=np.float64)).astype(np.int64)
    x0, y0 = xy.min(0)
    cx, cy = xy[:, 0] - x0, xy[:, 1] - y0
    w, h = int(cx.max()) + 1, int(cy.max()) + 1
    if y_up:
        cy = h - 1 - cy
    marks = {(int(cx[s]), int(cy[s])): ch for s, ch in (marks_by_state or {}).items()}
    return CellLayout(cx, cy, w, h, marks, coord_origin=(int(x0), int(y0)), y_up=y_up)


def layout_for(domain: str, prior) -> CellLayout | None:
    """The picture layout of a domain, or ``None`` when it has none (taxi, bandits, random MDPs)."""
    S = int(prior.num_states)
    terminal = np.asarray(prior.terminal, dtype=bool).reshape(-1)
    if domain in _CHAINS:
        return CellLayout(np.arange(S), np.zeros(S), S, 1, {(S - 1, 0): "G"})
    if domain in _LOOPS:
        # 0 -> 1..4 -> 0 (top row) and 0 -> 5..8 -> 0 (bottom row); 4 and 8 pay on returning.
        xs = [0] + [1 + i % 4 for i in range(S - 1)]
        ys = [0] + [i // 4 for i in range(S - 1)]
        return CellLayout(xs, ys, 5, 2, {(4, 0): "G", (4, 1): "G"})
    if domain == "bbrl_grid":
        L = int(round(S ** 0.5))
        s = np.arange(S)
        return CellLayout(s % L, s // L, L, L, {(L - 1, L - 1): "G"})
    if domain not in _COORD_GRIDS or getattr(prior, "coords", None) is None:
        return None
    xy = np.asarray(prior.coords, dtype=np.float64)
    marks = {}
    if domain in ("grid5", "grid10"):
        marks[S - 1] = "G"
    elif domain == "russell_norvig":
        state_of = getattr(prior, "state_of", {})
        for cell, ch in (((4, 3), "+"), ((4, 2), "-")):
            if cell in state_of:
                marks[state_of[cell]] = ch
    for s in np.flatnonzero(terminal):
        marks.setdefault(int(s), "T")
    layout = _from_xy(xy, domain in _Y_UP, marks)
    if domain == "dearden_maze":
        from .domains.grids import DEARDEN_MAZE

        for r, row in enumerate(DEARDEN_MAZE):
            for c, ch in enumerate(row.split()):
                if ch in "G$":
                    layout.marks[(c, r)] = ch
    return layout


def ansi_picture(layout: CellLayout, agent: tuple[int, int], extra_marks: dict | None = None,
                 footer: str = "") -> str:
    """The board as text: ``A`` the agent, ``#`` walls, ``.`` floor, other letters the marks."""
    marks = {**layout.marks, **(extra_marks or {})}
    lines = []
    for r in range(layout.height):
        row = []
        for c in range(layout.width):
            if (c, r) == tuple(agent):
                row.append("A")
            elif not layout.free[r, c]:
                row.append("#")
            else:
                row.append(marks.get((c, r), "."))
        lines.append(" ".join(row))
    if footer:
        lines.append(footer)
    return "\n".join(lines) + "\n"


def rgb_picture(layout: CellLayout, agent: tuple[int, int], extra_marks: dict | None = None,
                cell: int = 32) -> np.ndarray:
    """The board as a ``uint8`` image ``[height·cell, width·cell, 3]``; the agent is a disc."""
    marks = {**layout.marks, **(extra_marks or {})}
    h, w = layout.height, layout.width
    img = np.empty((h * cell, w * cell, 3), dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            key = marks.get((c, r), "floor") if layout.free[r, c] else "wall"
            img[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = _COLOURS.get(key, _COLOURS["T"])
    img[::cell, :] = _COLOURS["grid"]
    img[:, ::cell] = _COLOURS["grid"]
    c, r = agent
    yy, xx = np.mgrid[:cell, :cell]
    centre = (cell - 1) / 2
    disc = (yy - centre) ** 2 + (xx - centre) ** 2 <= (0.35 * cell) ** 2
    block = img[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell]
    block[disc] = _COLOURS["agent"]
    return img
