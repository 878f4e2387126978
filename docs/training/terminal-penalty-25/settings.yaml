# Oracle seeds 0-2, measured and not shipped (README, "Range beams and proximity shaping"): the
# randomised set's settings with collisions and wrong targets costing 25 instead of 10. Trained at 1e3bc7f
# with sgnav train --method oracle --seed S --preset quick --config settings.yaml --out DIR; validation.jsonl
# from benchmarks/bench_policy_validation.py --method oracle --seeds 0,1,2 --episodes 60 --protocol randomised.
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
    collision_penalty: 25.0
    wrong_target_penalty: 25.0
