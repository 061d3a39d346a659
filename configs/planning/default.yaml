# Planner (the paper's Table I and mpc.md's open choices) and closed-loop simulator.
# Defaults mirror calibration.planning.mpc.PlannerConfig / simulator.SimConfig
# (tests/planning/test_config.py keeps them equal).
planner:
  horizon: 12
  dt: 0.4
  q_u: [1.0, 1.0]
  q_h: 1000.0
  q_p: 1000.0
  q_md: 1000.0
  r_rob: 0.2
  r_ped: 0.2
  d_safe: 0.4
  p_col: 0.2
  v_min: 0.0
  v_max: 3.0
  omega_min: -0.2
  omega_max: 0.2
  v_start: 1.0
  sensing_range: 5.0
  max_slots: 20
  slot_bucket: 5
  slack_penalty: 100000.0
  scp_iterations: 3
  scp_tol: 0.01
  trust_theta: 0.5
  trust_v: 1.0
  trust_shrink: 0.5
  v_floor: 0.2
  md_cost: majorise
  turn_seeds: true
  ed_substeps: 2
  neutral_offset: 10.0
  goal_distance_floor: 0.3
sim:
  goal_tolerance: 0.3
  intrusion_radius: 0.6
  freeze_steps: 5
  freeze_distance: 0.1
  obs_len: 8
  short_history: pad
  window_frames: 40
  window_stride: 20
  split_cut: 0.7
  split_val_share: 0.1
  scene_margin: 1.0
  continuous_collision: true
workers: null      # episode processes (null: all cores; the study uses 1 per job)
figures:           # rollout figures (like the paper's Fig. 6)
  scenarios: [0]   # scenario indices to draw
  pairs: [bottom_top, bottomleft_topright]
