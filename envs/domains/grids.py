"""Grid domains: Grid5/Grid10 (Guez et al. 2012), the Russell–Norvig 4×3 world, Dearden's maze,
the BBRL Grid distribution and the variBAD gridworld (Zintgraf et al. 2020).
Definitions and exact values: ``docs/domains.md``."""
from __future__ import annotations

import torch

from ..priors import DirichletMDPPrior, GoalPrior, successor_form
from .chains import _bbrl, _full_prior_of_known

__all__ = ["grid", "grid5", "grid10", "russell_norvig", "dearden_maze", "bbrl_grid",
           "varibad_gridworld"]

# Compass moves as (dx, dy); rotating ±90° maps index i to (i ± 1) mod 4.
_MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0))  # up (y+1), right (x+1), down (y-1), left (x-1)


def _slip_moves(a: int, success: float):
    side = (1 - success) / 2
    return ((a, success), ((a + 1) % 4, side), ((a - 1) % 4, side))


def grid(size: int, alpha: float = 1.0) -> DirichletMDPPrior:
    """Guez et al.'s L×L grid: state ``x·L + y``, start 0, goal ``L²-1``. Moves succeed w.p. 0.8,
    else are rotated ±90° (0.1 each); walls mean stay. In the goal every action pays 1 and moves
    to 0. Prior: Dirichlet(``alpha``) over each (s, a)'s reachable next states."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 2:
        raise ValueError(f"grid: size must be an integer >= 2, got {size!r}")
    L = size
    goal = L * L - 1
    t = []
    for x in range(L):
        for y in range(L):
            s = x * L + y
            for a in range(4):
                if s == goal:
                    t.append((s, a, 0, 1.0, 1.0))
                    continue
                for m, p in _slip_moves(a, 0.8):
                    nx, ny = x + _MOVES[m][0], y + _MOVES[m][1]
                    if not (0 <= nx < L and 0 <= ny < L):
                        nx, ny = x, y
                    t.append((s, a, nx * L + ny, p, 0.0))
    succ, probs, rewards = successor_form(L * L, 4, t)
    coords = torch.tensor([[x, y] for x in range(L) for y in range(L)], dtype=torch.float32)
    return _full_prior_of_known(succ, probs, rewards, alpha, initial=0, discount=0.95,
                                name=f"grid{L}", coords=coords)


def grid5(alpha: float = 1.0) -> DirichletMDPPrior:
    """Grid5: 92.10 per 1000 steps."""
    return grid(5, alpha)


def grid10(alpha: float = 1.0) -> DirichletMDPPrior:
    """Grid10: 43.21 per 1000 steps."""
    return grid(10, alpha)


def russell_norvig(step_reward: float = -0.04) -> DirichletMDPPrior:
    """The 4×3 world of Russell & Norvig (AIMA, ch. 17): wall at (2,2), terminals +1 at (4,3) and
    −1 at (4,2), step reward −0.04, intended move 0.8, perpendicular 0.1 each, γ = 1.

    States number the 11 free cells column by column from (1,1); the terminal rewards are paid on
    entering, so ``V(s)`` equals the book's utility ``U(s)`` for every non-terminal cell. Start
    (1,1). ``state_of[(x, y)]`` maps a cell to its state.
    """
    cells = [(x, y) for x in range(1, 5) for y in range(1, 4) if (x, y) != (2, 2)]
    index = {c: i for i, c in enumerate(cells)}
    terminal_reward = {(4, 3): 1.0, (4, 2): -1.0}
    t = []
    for c in cells:
        s = index[c]
        for a in range(4):
            if c in terminal_reward:
                t.append((s, a, s, 1.0, 0.0))
                continue
            for m, p in _slip_moves(a, 0.8):
                n = (c[0] + _MOVES[m][0], c[1] + _MOVES[m][1])
                n = n if n in index else c
                t.append((s, a, index[n], p, step_reward + terminal_reward.get(n, 0.0)))
    succ, probs, rewards = successor_form(len(cells), 4, t)
    terminal = torch.tensor([c in terminal_reward for c in cells])
    coords = torch.tensor(cells, dtype=torch.float32)
    prior = _full_prior_of_known(succ, probs, rewards, 1.0, initial=index[(1, 1)],
                                 terminal=terminal, discount=1.0, name="russell-norvig-4x3",
                                 coords=coords)
    prior.state_of = index
    return prior


DEARDEN_MAZE = (
    ". X $ . X . G",
    ". X . . X . .",
    ". . . . . . .",
    "X X . . . X X",
    ". . . . . . $",
    "$ . . . . . X",
)


def dearden_maze(success: float = 0.9, alpha: float = 1.0) -> DirichletMDPPrior:
    """Dearden et al.'s (1998) flag maze: 33 free cells × 8 flag subsets = 264 states.

    State ``cell · 8 + flags`` (cells in reading order, flags as bits in reading order). A flag is
    collected on entering its cell; at the goal any action pays the number of flags held and
    returns to the start (0, 0) with none. Moves succeed w.p. ``success``, else are rotated ±90°;
    collisions stay. Exact: 90.50 per 1000 steps, 1825.96 per 20 000, V*(s0) = 0.7811 (γ 0.95).
    """
    if isinstance(success, bool) or not isinstance(success, (int, float)) or not 0 <= success <= 1:  # (and NaN)
        raise ValueError(f"dearden_maze: success must lie in [0, 1], got {success!r}")
    rows = [r.split() for r in DEARDEN_MAZE]
    free = [(x, y) for y, row in enumerate(rows) for x, ch in enumerate(row) if ch != "X"]
    cell_index = {c: i for i, c in enumerate(free)}
    flags = [(x, y) for (x, y) in free if rows[y][x] == "$"]
    flag_bit = {c: 1 << i for i, c in enumerate(flags)}
    goal = next((x, y) for (x, y) in free if rows[y][x] == "G")
    nf = 1 << len(flags)
    moves = ((0, -1), (1, 0), (0, 1), (-1, 0))  # north (row up), east, south, west
    t = []
    for c in free:
        for f in range(nf):
            s = cell_index[c] * nf + f
            for a in range(4):
                if c == goal:
                    t.append((s, a, 0, 1.0, float(bin(f).count("1"))))
                    continue
                for m, p in _slip_moves(a, success):
                    n = (c[0] + moves[m][0], c[1] + moves[m][1])
                    n = n if n in cell_index else c
                    nflags = f | flag_bit.get(n, 0)
                    t.append((s, a, cell_index[n] * nf + nflags, p, 0.0))
    succ, probs, rewards = successor_form(len(free) * nf, 4, t)
    coords = torch.tensor([list(c) for c in free for _ in range(nf)], dtype=torch.float32)
    return _full_prior_of_known(succ, probs, rewards, alpha, initial=0, discount=0.95,
                                name="dearden-maze", coords=coords)


def bbrl_grid(accurate: bool = True) -> DirichletMDPPrior:
    """BBRL Grid distribution: 5×5 cells (index ``row·5 + col``) × 4 actions (up, right, down,
    left); each move is "stay or move to the intended neighbour" (only stay at a wall); the two
    moves into cell 24 (19 moving down, 23 moving right) instead go to 0 with reward 10."""
    L = 5
    outcomes, known = {}, {}
    deltas = ((-1, 0), (0, 1), (1, 0), (0, -1))  # (drow, dcol): up, right, down, left
    for row in range(L):
        for col in range(L):
            s = row * L + col
            for a, (dr, dc) in enumerate(deltas):
                nr, nc = row + dr, col + dc
                if not (0 <= nr < L and 0 <= nc < L):
                    known[(s, a)] = (s, 0.0)
                    continue
                n = nr * L + nc
                if n == L * L - 1:
                    outcomes[(s, a)] = [(s, 0.0), (0, 10.0)]
                else:
                    outcomes[(s, a)] = [(s, 0.0), (n, 0.0)]
    return _bbrl(L * L, 4, outcomes, known, accurate, "bbrl-grid")


VARIBAD_EXCLUDED_GOALS = ((0, 0), (0, 1), (1, 0), (1, 1))


def varibad_gridworld(size: int = 5) -> GoalPrior:
    """variBAD's gridworld: ``size × size`` cells, state ``x·size + y``, start (0, 0); actions stay,
    up (y+1), right (x+1), down (y−1), left (x−1), deterministic and clipped at walls. The goal is
    uniform over the cells other than (0,0), (0,1), (1,0), (1,1); reward +1 on the goal cell
    (every step spent there) and −0.1 elsewhere. Use ``H = 15``, 4 episodes per trial."""
    if size < 3:
        raise ValueError(f"varibad_gridworld: size must be >= 3, got {size}")
    L = size
    acts = ((0, 0), (0, 1), (1, 0), (0, -1), (-1, 0))
    succ = torch.zeros(L * L, len(acts), 1, dtype=torch.long)
    for x in range(L):
        for y in range(L):
            for a, (dx, dy) in enumerate(acts):
                nx, ny = min(max(x + dx, 0), L - 1), min(max(y + dy, 0), L - 1)
                succ[x * L + y, a, 0] = nx * L + ny
    goals = [x * L + y for x in range(L) for y in range(L) if (x, y) not in VARIBAD_EXCLUDED_GOALS]
    coords = torch.tensor([[x, y] for x in range(L) for y in range(L)], dtype=torch.float32)
    return GoalPrior(succ, goals, goal_reward=1.0, step_reward=-0.1, initial=0, discount=0.95,
                     name=f"varibad-gridworld-{L}x{L}", coords=coords)
