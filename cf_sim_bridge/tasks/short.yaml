# A short task for fast tests: fs v-f fs f-f 2f-2f fs in about 9 s of simulated time.
# Format: see cf_sim_bridge/tasks.py and A.yaml.
name: short
description: fs v-f fs f-f 2f-2f fs, short holds (for tests)
waypoints:
  - {cf: fs, gap_m: {floor: 0.02, wall_x: 0.04, wall_y: 0.05}, tilt_deg: [12, -14, 0], hold_s: 0.6}
  - {gap_m: {floor: 0.004}, move_s: 0.6}
  - {cf: v-f, press_n: {floor: 12}, move_s: 0.6, hold_s: 1.0}
  - {cf: fs, gap_m: {floor: 0.01}, tilt_deg: [0, 0, 0], move_s: 0.8, hold_s: 0.8}
  - {gap_m: {floor: 0.003}, move_s: 0.4}
  - {cf: f-f, press_n: {floor: 15}, move_s: 0.6, hold_s: 1.0}
  - {press_n: {wall_x: 25}, move_s: 1.0}
  - {cf: 2f-2f, press_n: {wall_x: 10}, move_s: 0.3, hold_s: 1.0}
  - {cf: fs, gap_m: {floor: 0.02, wall_x: 0.03}, move_s: 0.8, hold_s: 0.6}
