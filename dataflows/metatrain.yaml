# Distributed Reptile meta-training: a coordinator holds the meta-weights; any number of
# workers, on any machines, compute the meta-batch's inner loops. Workers may join, leave or
# die mid-run: their tasks are re-assigned. Checkpoints are `gasflow train`'s (run directory
# `runs/metatrain`), read by `gasflow eval` and `fewshot/segment`.
#
# All in one process (a coordinator and one worker; Ctrl-C checkpoints the last iteration):
#   gasflow dataset synth --out data/gas-graspnet ... && gasflow dataset gas --graspnet data/gas-graspnet --out data/gas
#   gasflow run dataflows/metatrain.yaml
# Over machines: one coordinator, then as many workers as you like (each holding the same
# shards), in any order; on a real network replace 127.0.0.1 with the coordinator's address:
#   gasflow run dataflows/metatrain.yaml --machine coordinator
#   gasflow run dataflows/metatrain.yaml --machine worker          # once per worker process
# Continue a stopped run: set `resume: true` below (or copy the file) and start it again.
name: metatrain
startup_timeout_s: 120
machines:
  coordinator: { zenoh: { mode: peer, listen: [tcp/127.0.0.1:7460] } }
  worker: { zenoh: { mode: peer, connect: [tcp/127.0.0.1:7460] } }
nodes:
  - id: coordinator
    operator: metatrain/coordinator
    machine: coordinator
    params:
      shards: data/gas
      out: runs/metatrain
      config: models/train-configs/b16-128px-per-iteration.json
      resume: false
  - id: worker
    operator: metatrain/worker
    machine: worker
    inputs: { progress: coordinator/progress }
    params: { shards: data/gas }
