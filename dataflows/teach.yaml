# Teach on a replayed scene: the camera loops over the demo scene at 1 frame/s; open
# http://127.0.0.1:8080/#token=<your token>, click the grasp area, press Enter to accept.
# Accepted demonstrations land in data/tasks (Parquet, one file each) and on teach/demonstration.
#   gasflow demo                                        # once, to generate the scene
#   mkdir -p secrets && head -c 24 /dev/urandom | base64 > secrets/teach-tokens
#   gasflow run dataflows/teach.yaml
name: teach
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: out/demo/graspnet/scenes/scene_0000, loop: true, rate_hz: 1 }
  - id: teach
    operator: teach/web
    inputs: { frame: camera/frame }
    params: { listen: "127.0.0.1:8080", store: data/tasks, tokens_file: secrets/teach-tokens }
  - id: record
    operator: record/files
    inputs: { demonstrations: teach/demonstration }
    params: { dir: out/teach/demonstrations }
