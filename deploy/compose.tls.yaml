# Mutual TLS for deploy/compose.yaml: layered over it, every role's gRPC links (ingest, weights,
# the actor registry, stats) and every container's health check use the certificates in
# $SKILD_CERTS (docs/security.md):
#
#   SKILD_CERTS=/path/to/certs docker-compose -f deploy/compose.yaml -f deploy/compose.tls.yaml up -d
#   skild stats --addr 127.0.0.1:50052 --tls-cert op.pem --tls-key op.key --tls-ca ca.pem
#
# $SKILD_CERTS holds ca.pem (the CA), and skild.pem with its key skild.key: one certificate for
# every role, signed by the CA and naming the hosts the roles are reached at (model-server,
# learner, localhost, 127.0.0.1). The roles read them from SKILD_TLS_CERT, SKILD_TLS_KEY and
# SKILD_TLS_CA, and so does `skild health` inside each container. The actor-shm replicas ship
# over shared memory, which TLS does not cover; their registry, weights and health links use it.
version: "2.4"

x-tls-env: &tls-env
  SKILD_TLS_CERT: /certs/skild.pem
  SKILD_TLS_KEY: /certs/skild.key
  SKILD_TLS_CA: /certs/ca.pem

x-certs: &certs "${SKILD_CERTS:?set SKILD_CERTS to the folder with ca.pem, skild.pem and skild.key}:/certs:ro"

services:
  model-server:
    environment: *tls-env
    volumes:
      - *certs
  learner:
    environment: *tls-env
    volumes:
      - *certs
  actor:
    environment: *tls-env
    volumes:
      - *certs
  actor-shm:
    environment: *tls-env
    volumes:
      - *certs
