# Out-of-distribution run for unknown-CF rejection (issue 6): task B's sequence
# fs f-f 2f-2f f-f fs with contact forces about 5x those of tasks A and B.
# Format: see cf_sim_bridge/tasks.py and A.yaml.
name: ood_heavy
description: fs f-f 2f-2f f-f fs pressed about 5x harder than tasks A and B (out of distribution)
waypoints:
  - {cf: fs, gap_m: {floor: 0.06, wall_x: 0.07, wall_y: 0.05}, tilt_deg: [0, 0, 0], hold_s: 2.0}
  - {gap_m: {floor: 0.004}, move_s: 1.5}
  - {cf: f-f, press_n: {floor: 75}, move_s: 1.5, hold_s: 3.0}
  # slide into wall_x, pushing harder than the floor's friction, then ease off
  - {press_n: {wall_x: 125}, move_s: 2.0}
  - {cf: 2f-2f, press_n: {wall_x: 50}, move_s: 0.5, hold_s: 3.0}
  - {cf: f-f, gap_m: {wall_x: 0.03}, move_s: 1.5, hold_s: 3.0}
  - {cf: fs, gap_m: {floor: 0.05}, move_s: 1.2, hold_s: 2.0}
