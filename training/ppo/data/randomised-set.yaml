# Training settings of the shipped randomised-protocol set (control_client/checkpoints/randomised/):
#   sgnav train --all --preset quick --config training/ppo/data/randomised-set.yaml --parallel 2 \
#       --out control_client/checkpoints/randomised
# Every method and seed: Layout A randomised scenes, 600 episodes, the preset's PPO settings, final checkpoint.
episodes: 600
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
