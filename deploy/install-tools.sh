#!/bin/sh
# Installs what the deployment and its tests use beside gasflow: openssl (deploy/make-certs.sh)
# and iproute2 (`ip netns`: tests/shipped_dataflows.rs runs the cloud-edge dataflow in network
# namespaces). Idempotent: does nothing when both are there. Needs root to install.
set -eu

if command -v openssl >/dev/null && command -v ip >/dev/null; then
    echo "openssl and ip (iproute2) are already installed"
    exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "install-tools.sh: needs root to apt-get install openssl iproute2" >&2
    exit 1
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update
apt-get install -y --no-install-recommends openssl iproute2
