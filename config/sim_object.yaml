# The part the simulated arm holds: the scene's cube (cf_sim_bridge/scene.py, SceneConfig
# cube_side_m), the tool frame at its centre. State it to train the geometry recipe:
#   cf-recognition train run_a1 --out model.npz --object config/sim_object.yaml
sides_m: 0.07                            # one length for a cube, or [x, y, z] (m)
tool_to_object: [0, 0, 0, 0, 0, 0, 1]    # the box's centre (m) and axes (qx qy qz qw) in the tool frame
