# One Oracle run (seed 0) taken to 3,000 episodes in one stage, every second periodic checkpoint (about
# every 100,000 steps) scored on 60 validation episodes a task (README, "More budget"). Trained at
# 1e3bc7f with
#   sgnav train --method oracle --seed 0 --preset quick --config settings.yaml --out DIR
# and each checkpoint scored with benchmarks/bench_policy_validation.py --method oracle --seeds 0
# --episodes 60 --protocol randomised. validation.jsonl: one line a checkpoint (episodes trained,
# success rate a task, outcome counts).
episodes: 3000
keep_checkpoints: 100
checkpoint_every: 50000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
