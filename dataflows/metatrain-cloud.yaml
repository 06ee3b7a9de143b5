# dataflows/metatrain.yaml in the cloud-edge deployment (docs/deploy.md): the coordinator and
# any number of workers are clients of the deployment's router over mutual TLS, the
# coordinator as identity `compute`, each worker as `worker`; the router's access control lets
# the coordinator serve weights and hand out tasks, and workers answer them, nothing more.
# Every worker holds the same train shards.
#   sh deploy/make-certs.sh                                   # once: test CA and certificates
#   gasflow router --config deploy/cloud-edge/router.json5
#   gasflow run dataflows/metatrain-cloud.yaml --machine coordinator
#   gasflow run dataflows/metatrain-cloud.yaml --machine worker      # once per worker, anywhere
name: metatrain
startup_timeout_s: 120
router: { zenoh: deploy/cloud-edge/router.json5 }
machines:
  coordinator: { zenoh: deploy/cloud-edge/compute.json5 }
  worker: { zenoh: deploy/cloud-edge/worker.json5 }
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
