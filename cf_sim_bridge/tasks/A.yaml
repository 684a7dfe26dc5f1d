# Task A of the paper: fs v-f fs e-f fs ef-2f f-f 2f-2f 3f-3f f-f fs.
# Format: see cf_sim_bridge/tasks.py. Planes: floor (z = corner z), wall_x (x = corner x),
# wall_y (y = corner y); the cube lives at x < corner x, y < corner y, z > corner z.
# Gaps in m (clearance of the cube's nearest vertex), forces in N, angles in degrees, times in s.
# A seed draws one run of the program repeated on the same stand (motion: programmed, the
# default): the script as written, with the robot's repeatability, the surfaces' friction and
# the FRI's sensor errors varying. "motion: guided" (or simulate --motion guided) makes it an
# operator's hand-guided demonstration instead; see cf_sim_bridge/tasks.py, MOTIONS. A
# "variation:" mapping here would override either's defaults. simulate --program-seed N runs
# another program of the same CFs instead (forces, gaps and tilts drawn anew within a
# "program:" mapping's ranges, or the defaults of cf_sim_bridge/tasks.py, PROGRAM_DEFAULTS).
name: A
description: fs v-f fs e-f fs ef-2f f-f 2f-2f 3f-3f f-f fs (train on one run, test on another)
waypoints:
  - {cf: fs, gap_m: {floor: 0.06, wall_x: 0.09, wall_y: 0.09}, tilt_deg: [0, 0, 0], hold_s: 2.0}
  # v-f: tilted about x and y so that a single vertex is lowest; hover, then press
  - {gap_m: {floor: 0.004, wall_x: 0.05, wall_y: 0.06}, tilt_deg: [12, -14, 0], move_s: 2.0}
  - {cf: v-f, press_n: {floor: 12}, move_s: 1.0, hold_s: 3.0}
  - {cf: fs, gap_m: {floor: 0.04}, move_s: 1.0, hold_s: 2.0}
  # e-f: tilted about x only, so the lowest edge is parallel to the floor
  - {gap_m: {floor: 0.004}, tilt_deg: [16, 0, 0], move_s: 1.5}
  - {cf: e-f, press_n: {floor: 12}, move_s: 1.0, hold_s: 3.0}
  - {cf: fs, gap_m: {floor: 0.04}, move_s: 1.0, hold_s: 2.0}
  # ef-2f: turned about z only: the bottom face on the floor, a vertical edge on wall_x;
  # hover a few mm from both planes, then press both at once
  - {gap_m: {floor: 0.003, wall_x: 0.003}, tilt_deg: [0, 0, 15], move_s: 2.5}
  - {cf: ef-2f, press_n: {floor: 15, wall_x: 8}, move_s: 1.0, hold_s: 3.0}
  # f-f: leave the wall and turn flat, still pressing the floor
  - {cf: f-f, press_n: {floor: 15}, gap_m: {wall_x: 0.025}, tilt_deg: [0, 0, 0], move_s: 1.5,
     hold_s: 3.0}
  # 2f-2f: slide into wall_x, pushing harder than the floor's friction, then ease off;
  # 3f-3f: the same into wall_y, against the friction of the floor and wall_x
  - {press_n: {wall_x: 25}, move_s: 1.5}
  - {cf: 2f-2f, press_n: {wall_x: 10}, move_s: 0.5, hold_s: 3.0}
  - {press_n: {wall_y: 30}, move_s: 1.5}
  - {cf: 3f-3f, press_n: {wall_y: 10}, move_s: 0.5, hold_s: 3.0}
  # f-f: back out of the corner along the floor
  - {cf: f-f, press_n: {floor: 15}, gap_m: {wall_x: 0.03, wall_y: 0.03}, move_s: 1.5, hold_s: 3.0}
  - {cf: fs, gap_m: {floor: 0.05}, move_s: 1.2, hold_s: 2.0}
