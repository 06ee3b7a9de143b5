# Replays the Kinect frames of one GraspNet-format scene and records them to out/replay,
# all in one process on the embedded default Zenoh session.
#   gasflow run dataflows/replay.yaml
name: replay
nodes:
  - id: camera
    operator: camera/graspnet
    params: { scene: data/graspnet/scenes/scene_0000, camera: kinect, rate_hz: 0 }
    outputs: [frame]
  - id: record
    operator: record/files
    inputs: { frames: camera/frame }
    params: { dir: out/replay }
