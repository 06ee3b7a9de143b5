# Grasping with a perfect grasp area, no learning: replay a generated scene, take the
# ground-truth grasp area of its drill (the grip), plan grasps inside it, execute the best one
# in simulation on the scene's true geometry, record it all. (`gasflow demo` runs the whole
# loop with a learned grasp area instead.) Generate the scene once, then run:
#   gasflow dataset synth --out out/demo/graspnet --scenes 1 --size 640x360 --frames 6 --seed 0
#   gasflow run dataflows/replay-true-grip.yaml
name: replay-true-grip
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: out/demo/graspnet/scenes/scene_0000 }
  - id: grip
    operator: camera/part-mask
    inputs: { frame: camera/frame }
    params: { scene: out/demo/graspnet/scenes/scene_0000, kind: drill, part: grip, task: drill_grip }
  - id: planner
    operator: grasp/planner
    inputs: { frame: camera/frame, mask: grip/mask }
    # Poses in the table frame (the frame's camera pose is the hand-eye transform).
    params: { planner: { top_k: 10 }, base_from_frame_pose: true }
  - id: robot
    operator: execute/sim
    inputs: { grasps: planner/grasps }
    params:
      scene: out/demo/graspnet/scenes/scene_0000
      kind: drill
      part: grip
      attempts: 1
      # The workspace is the table (1 x 1 m, top at z = 0) and 0.5 m above it.
      safety: { ttl_s: 30, workspace_min: [-0.5, -0.5, -0.01], workspace_max: [0.5, 0.5, 0.5] }
  - id: record
    operator: record/files
    inputs: { frames: camera/frame, masks: grip/mask, grasps: planner/grasps, results: robot/result }
    params: { dir: out/replay-true-grip/recorded }
