# The same replay split over two machines: the camera on the edge (the robot), the recorder on
# a compute node. Start one process per machine, in any order:
#   gasflow run dataflows/replay-two-machines.yaml --machine compute
#   gasflow run dataflows/replay-two-machines.yaml --machine edge
name: replay2
startup_timeout_s: 60
machines:
  edge: { zenoh: deploy/zenoh/edge.json5 }
  compute: { zenoh: deploy/zenoh/compute.json5 }
nodes:
  - id: camera
    operator: camera/graspnet
    machine: edge
    params: { scene: data/graspnet/scenes/scene_0000, rate_hz: 2 }
  - id: record
    operator: record/files
    machine: compute
    inputs: { frames: camera/frame }
    params: { dir: out/replay2 }
