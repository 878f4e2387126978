# Oracle seeds 0-2 with the randomised set's candidate settings (README, "Range beams and proximity
# shaping"): five rays a beam and the proximity penalty measured to other candidates' stand-off regions.
# Trained at 1e3bc7f with sgnav train --method oracle --seed S --preset quick --config settings.yaml --out DIR;
# validation.jsonl (and shipped-oracle-validation.jsonl, the shipped randomised Oracle on the same episodes)
# from benchmarks/bench_policy_validation.py --method oracle --seeds 0,1,2 --episodes 60 --protocol randomised,
# with every episode's record.
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
