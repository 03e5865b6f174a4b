# Environment config for the CBF stress test: plan turns at 55 deg steering (R = 0.69 m for 5
# trolleys) instead of the default 40 deg, tighter than the CBF's 50 deg band allows, so the
# controller's safety filter has to hold the robots back. Everything else keeps the defaults.
#   python -m baselines.evaluate --scenario u_turn --env-config configs/tight_turns.yaml [--no-cbf]
planner:
  steer_deg: 55.0
