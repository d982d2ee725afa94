"""The shipped domains, as task priors. ``DOMAINS`` maps a name to its builder."""
from .chains import chain, double_loop, generalised_chain, generalised_double_loop, riverswim
from .grids import (
    bbrl_grid,
    dearden_maze,
    grid,
    grid5,
    grid10,
    russell_norvig,
    varibad_gridworld,
)
from .others import bernoulli_bandit, random_dirichlet_mdp, taxi

DOMAINS = {
    "chain": chain,
    "double_loop": double_loop,
    "grid5": grid5,
    "grid10": grid10,
    "dearden_maze": dearden_maze,
    "riverswim": riverswim,
    "russell_norvig": russell_norvig,
    "taxi": taxi,
    "bernoulli_bandit": bernoulli_bandit,
    "generalised_chain": generalised_chain,
    "generalised_double_loop": generalised_double_loop,
    "bbrl_grid": bbrl_grid,
    "random_dirichlet_mdp": random_dirichlet_mdp,
    "varibad_gridworld": varibad_gridworld,
}


def make_domain(name: str, **kwargs):
    """Build a domain prior by name (see ``DOMAINS``)."""
    if name not in DOMAINS:
        raise ValueError(f"unknown domain {name!r}; choose one of {sorted(DOMAINS)}")
    return DOMAINS[name](**kwargs)


__all__ = ["DOMAINS", "make_domain", *DOMAINS, "grid"]
