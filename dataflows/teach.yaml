# Teach on a replayed scene, with the model in the loop: the camera loops over a generated scene
# at 1 frame/s; open http://127.0.0.1:8080/#token=<your token>, click the grasp area, press
# Enter to accept. Each accepted demonstration is stored in data/tasks (Parquet, one file each),
# adapts the shipped meta-checkpoint to the task (fewshot/segment, in the background), and the
# task picker shows the adaptation status. Once adapted, every frame gets a predicted grasp
# area, which the page offers in review mode (accept it, or fix it with clicks: a new
# demonstration), and the planner plans grasps inside it.
#   gasflow dataset synth --out out/demo/graspnet --scenes 1 --size 640x360 --frames 6 --seed 0   # once: the scene
#   mkdir -p secrets && head -c 24 /dev/urandom | base64 > secrets/teach-tokens
#   gasflow run dataflows/teach.yaml                    # Ctrl-C stops it
name: teach
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: out/demo/graspnet/scenes/scene_0000, loop: true, rate_hz: 1 }
  - id: teach
    operator: teach/web
    inputs: { frame: camera/frame, prediction: segment/mask, status: segment/status }
    params: { listen: "127.0.0.1:8080", store: data/tasks, tokens_file: secrets/teach-tokens }
  - id: segment
    operator: fewshot/segment
    inputs: { frame: camera/frame, demonstration: teach/demonstration }
    params: { checkpoint: models/parts-w256, shots: 10 }
  - id: planner
    operator: grasp/planner
    inputs: { frame: camera/frame, mask: segment/mask }
    params: { planner: { top_k: 10 }, base_from_frame_pose: true }
  - id: record
    operator: record/files
    inputs: { demonstrations: teach/demonstration, masks: segment/mask, grasps: planner/grasps }
    params: { dir: out/teach/recorded }
