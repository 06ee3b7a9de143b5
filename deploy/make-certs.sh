#!/bin/sh
# Makes a test certificate authority and one certificate per identity of a gasflow cloud-edge
# deployment (deploy/cloud-edge/*.json5 read them from secrets/pki/ by default):
#   ca.pem                         the authority every machine trusts (its key: ca.key)
#   router.pem, router.key         the router's server certificate
#   edge / compute / teach / worker .pem .key   client certificates; the common name is the
#                                  identity the router's access control knows the machine by
# Usage: sh deploy/make-certs.sh [OUT_DIR] [ROUTER_NAME_OR_IP ...]
#   OUT_DIR defaults to secrets/pki; the router's names default to localhost and 127.0.0.1,
#   and must include the name or address the machines connect to (tls/NAME:7447).
# For production use your own CA; keep the .key files on their machine only (mode 0600).
set -eu
out=${1:-secrets/pki}
[ $# -gt 0 ] && shift
[ $# -eq 0 ] && set -- localhost 127.0.0.1
command -v openssl >/dev/null || { echo "make-certs.sh: openssl is needed (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$out"
umask 077
cd "$out"
days=825
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -s ca.pem ] || [ ! -s ca.key ]; then
  key ca.key
  # a name of its own, so that certificates of two such CAs are told apart
  openssl req -x509 -new -key ca.key -out ca.pem -days "$days" -subj "/CN=gasflow test CA $(openssl rand -hex 4)" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
fi

sans=""
for name in "$@"; do
  case "$name" in
    *[!0-9.]*) case "$name" in *:*) entry="IP:$name" ;; *) entry="DNS:$name" ;; esac ;;
    *) entry="IP:$name" ;;
  esac
  sans="${sans:+$sans,}$entry"
done

for id in router edge compute teach worker; do
  key "$id.key"
  openssl req -new -key "$id.key" -out "$id.csr" -subj "/CN=$id"
  if [ "$id" = router ]; then san="DNS:router,$sans"; else san="DNS:$id"; fi
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectKeyIdentifier=hash\nauthorityKeyIdentifier=keyid\nsubjectAltName=%s\n' "$san" > "$id.ext"
  openssl x509 -req -in "$id.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
    -extfile "$id.ext" -out "$id.pem" 2>/dev/null
  rm -f "$id.csr" "$id.ext"
done
rm -f ca.srl
chmod 0644 ./*.pem
echo "make-certs.sh: CA and certificates for router ($sans), edge, compute, teach, worker in $out"
