# The paper's Fig. 8 on LunarLanderContinuous: sample complexity to the target (200) under one protocol,
# 200,000 samplings, an evaluation of 100 episodes every 10,000. Run it with benchmarks/fig8.sh. Every run
# trains alone in its worker process, so that each piece of the grid takes about an hour or two on one core
# and the grid can be trained piece by piece on machines that do not keep their files (fig8.sh keeps the
# finished runs without their checkpoints and restores them). Five seeds batched in one process would be
# about a quarter cheaper but take four to five hours before any of them is finished. SIAC's update is
# compiled (float32, equal to the eager update up to rounding: docs/performance.md), as in the
# confirmation of docs/sample-efficiency.md. Arms are claimed in the order listed: `l5-sac-like` (the
# candidate of docs/sample-efficiency.md, not the paper) and zoo SAC first, since that comparison needs
# only them. SB3's CrossQ is left out for its cost (benchmarks/fig8.sh says how much).
envs: [LunarLanderContinuous-v3]
seeds: 0-2
total_steps: 200000
eval_every: 10000
eval_episodes: 100
checkpoint_every: 10000
arms:
  - {algo: siac, preset: l5-sac-like, name: siac-l5-sac-like, seeds: 0-4, overrides: {compile_update: true}}
  - {algo: sb3-sac, preset: zoo, name: sb3-sac-zoo, seeds: 0-4}
  - {algo: siac, preset: l5, name: siac-l5, seeds: 0-4, overrides: {compile_update: true}}
  - {algo: sb3-sac, preset: table-iv-a, name: sb3-sac-table-iv-a}
  - {algo: sb3-td3, preset: zoo, name: sb3-td3-zoo}
  - {algo: sb3-ppo, preset: zoo, name: sb3-ppo-zoo}
  - {algo: sac, preset: zoo-lunarlander, name: sac-zoo}
