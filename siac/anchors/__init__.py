"""External anchors: Stable-Baselines3's and sb3-contrib's algorithms trained under this project's protocol
(our evaluator, evaluation points and sample accounting, our run directory), and rl-baselines3-zoo's tuned
hyperparameters read from the installed zoo. The packages are optional (the ``anchors`` extra); this
package imports none of them until an anchor is built or a zoo file is read."""


def algorithm_entries() -> list:
    """The registry entries of the anchors: sb3-sac, sb3-td3, sb3-ppo, sb3-a2c, sb3-crossq and sb3-tqc."""
    from siac.algos.registry import AlgorithmEntry

    from .config import ANCHORS
    from .sb3 import SB3Agent

    return [AlgorithmEntry(a.name, f"{a.description}, trained under this project's protocol", a.config_class,
                           a.presets, "zoo", a.make_config, SB3Agent) for a in ANCHORS.values()]
