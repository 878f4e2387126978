# Training settings of the shipped paper-protocol set (control_client/checkpoints/paper/):
# every method and seed, Layout A paper scenes, 1,000 episodes, the preset's PPO settings, final
# checkpoint. The set was trained in two stages, each the same for every run: 600 episodes
#   sgnav train --all --preset quick --config training/ppo/data/paper-set.yaml --episodes 600 \
#       --parallel 2 --out STAGE1
# then on to 1,000 from the first stage's zips (a new optimizer: the zips hold none)
#   sgnav train --all --preset quick --config training/ppo/data/paper-set.yaml --parallel 2 \
#       --continue-from STAGE1 --out control_client/checkpoints/paper
# The run records list both stages ("stages"). One 1,000-episode run per method and seed (the second
# command without --continue-from) is the single-stage way to the same budget.
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: paper
