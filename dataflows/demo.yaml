# The demo `gasflow demo` runs (it generates the scene first): replay a generated scene, take
# the ground-truth grasp area of its drill (the grip), plan grasps inside it, record it all.
#   gasflow demo                       # or, once the scene exists:
#   gasflow run dataflows/demo.yaml
name: demo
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
    params: { planner: { top_k: 10 } }
  - id: record
    operator: record/files
    inputs: { frames: camera/frame, masks: grip/mask, grasps: planner/grasps }
    params: { dir: out/demo/recorded }
