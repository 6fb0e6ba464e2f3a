"""External anchors: Stable-Baselines3's and sb3-contrib's algorithms trained under this project's protocol
(our evaluator, evaluation points and sample accounting, our run directory), and rl-baselines3-zoo's tuned
hyperparameters read from the installed zoo. The packages are optional (the ``anchors`` extra); this
package imports none of them until an anchor is built or a zoo file is read."""

