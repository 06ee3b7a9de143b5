# The paper's pipeline end to end, with a simulated teacher instead of a person: the camera
# replays a generated scene slowly; on the first 2 frames a simulated teacher clicks the drill's
# grip as the standard click protocol does (against the ground truth) and accepts the
# segmentation; fewshot/segment adapts the shipped meta-checkpoint to those demonstrations and
# predicts the grip on the frames that follow; the planner plans grasps only inside the
# prediction; the simulated robot executes the best one on the scene's true geometry.
#   gasflow dataset synth --out out/demo/graspnet --scenes 1 --size 640x360 --frames 6 --seed 0   # once: the scene
#   gasflow run dataflows/paper.yaml   # about 2 minutes; results in out/paper/recorded
name: paper
nodes:
  - id: camera
    operator: camera/graspnet
    # 15 s between frames leaves time to adapt between them on 2 CPU cores.
    params: { scene: out/demo/graspnet/scenes/scene_0000, rate_hz: 0.066 }
  - id: truth
    operator: camera/part-mask
    inputs: { frame: camera/frame }
    params: { scene: out/demo/graspnet/scenes/scene_0000, kind: drill, part: grip, task: drill_grip }
  - id: teacher
    operator: teach/simulated
    inputs: { frame: camera/frame, truth: truth/mask }
    params: { task: drill_grip, demonstrations: 2 }
  - id: segment
    operator: fewshot/segment
    inputs: { frame: camera/frame, demonstration: teacher/demonstration }
    params: { checkpoint: models/parts-w256 }
  - id: planner
    operator: grasp/planner
    inputs: { frame: camera/frame, mask: segment/mask }
    params: { planner: { top_k: 10 }, base_from_frame_pose: true }
  - id: robot
    operator: execute/sim
    inputs: { grasps: planner/grasps }
    params:
      scene: out/demo/graspnet/scenes/scene_0000
      kind: drill
      part: grip
      safety: { ttl_s: 60, workspace_min: [-0.5, -0.5, -0.01], workspace_max: [0.5, 0.5, 0.5] }
  - id: record
    operator: record/files
    inputs: { demonstrations: teacher/demonstration, masks: segment/mask, statuses: segment/status, grasps: planner/grasps, results: robot/result }
    params: { dir: out/paper/recorded }
