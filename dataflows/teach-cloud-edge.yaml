# dataflows/teach.yaml split over a cloud-edge deployment (docs/deploy.md): the robot's machine
# (`edge`: camera, executor, recorder), a compute node in a cloud (`compute`: fewshot/segment,
# grasp/planner) and the teaching page (`teach`), each a client of one Zenoh router over mutual
# TLS; the router's access control lets each identity publish and subscribe only to what its
# nodes need. A link that drops for less than upstream_grace_s is survived: the nodes wait
# for their upstreams to come back, the page sends its stored demonstrations again, and the
# executor refuses grasp sets older than their time-to-live.
#   sh deploy/make-certs.sh                                   # once: test CA and certificates
#   gasflow dataset synth --out out/demo/graspnet --scenes 1 --size 640x360 --frames 6 --seed 0
#   mkdir -p secrets && head -c 24 /dev/urandom | base64 > secrets/teach-tokens
#   gasflow router --config deploy/cloud-edge/router.json5    # then, in any order, one each:
#   gasflow run dataflows/teach-cloud-edge.yaml --machine compute
#   gasflow run dataflows/teach-cloud-edge.yaml --machine teach
#   gasflow run dataflows/teach-cloud-edge.yaml --machine edge
name: teach-ce
startup_timeout_s: 120
upstream_grace_s: 60
router: { zenoh: deploy/cloud-edge/router.json5 }
machines:
  edge: { zenoh: deploy/cloud-edge/edge.json5 }
  compute: { zenoh: deploy/cloud-edge/compute.json5 }
  teach: { zenoh: deploy/cloud-edge/teach.json5 }
nodes:
  - id: camera
    operator: camera/graspnet
    machine: edge
    compression: { frame: zstd }   # the WAN link: 47 % of the bytes (docs/deploy.md)
    params: { scene: out/demo/graspnet/scenes/scene_0000, loop: true, rate_hz: 1 }
  - id: teach
    operator: teach/web
    machine: teach
    inputs: { frame: camera/frame, prediction: segment/mask, status: segment/status }
    params: { listen: "127.0.0.1:8080", store: data/tasks, tokens_file: secrets/teach-tokens }
  - id: segment
    operator: fewshot/segment
    machine: compute
    inputs: { frame: camera/frame, demonstration: teach/demonstration }
    params: { checkpoint: models/parts-w256, shots: 10 }
  - id: planner
    operator: grasp/planner
    machine: compute
    inputs: { frame: camera/frame, mask: segment/mask }
    params: { planner: { top_k: 10 }, base_from_frame_pose: true }
  - id: robot
    operator: execute/sim
    machine: edge
    inputs: { grasps: planner/grasps }
    params:
      scene: out/demo/graspnet/scenes/scene_0000
      kind: drill
      part: grip
      safety: { ttl_s: 10, workspace_min: [-0.5, -0.5, -0.01], workspace_max: [0.5, 0.5, 0.5] }
  - id: record
    operator: record/files
    machine: edge
    inputs: { grasps: planner/grasps, results: robot/result }
    params: { dir: out/teach-ce/recorded }
