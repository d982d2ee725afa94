"""RL² (Duan et al. 2016; Wang et al. 2016) with PPO on the gridworld: a GRU policy trained end to end.

    brl run rl2 [env=gridworld|gridworld3] [seed=S] [collector.total_frames=N] [key=value ...]
    python recipes/rl2/rl2.py [-m] [key=value ...]

The policy's recurrent encoder reads the state, the previous action, reward and inner-episode flag
(``RL2Inputs``); its hidden state is reset only when a trial starts. Same loop, evaluation, logging and
checkpoints as ``brl run varibad`` (see that recipe), with no decoder and no KL.
"""
from __future__ import annotations

import hydra

from brl_recipes.schema import recipe_main
from brl_recipes.varibad import varibad


def run(cfg, overrides=None):
    """The variBAD recipe's run; this recipe's config sets ``agent: rl2``."""
    return varibad.run(cfg, overrides, recipe="rl2")


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
