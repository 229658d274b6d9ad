# Mutual TLS for deploy/stack.yaml: layered over it, every role's gRPC links and every task's
# health check use the certificates of $SKILD_CERTS, shipped to the nodes as swarm secrets:
#
#   SKILD_CERTS=/path/to/certs docker stack deploy --resolve-image never \
#     -c deploy/stack.yaml -c deploy/stack.tls.yaml skild
#
# $SKILD_CERTS holds ca.pem, skild.pem and skild.key: one certificate for every role, signed by
# the CA and naming the hosts the roles are reached at (model-server, learner, localhost,
# 127.0.0.1; docs/security.md). The roles read them from SKILD_TLS_CERT, SKILD_TLS_KEY and
# SKILD_TLS_CA, and so does `skild health` inside each task.
version: "3.8"

x-tls-env: &tls-env
  SKILD_TLS_CERT: /run/secrets/skild.pem
  SKILD_TLS_KEY: /run/secrets/skild.key
  SKILD_TLS_CA: /run/secrets/ca.pem

x-tls-secrets: &tls-secrets
  - skild.pem
  - skild.key
  - ca.pem

services:
  model-server:
    environment: *tls-env
    secrets: *tls-secrets
  learner:
    environment: *tls-env
    secrets: *tls-secrets
  actor:
    environment: *tls-env
    secrets: *tls-secrets

secrets:
  skild.pem:
    file: ${SKILD_CERTS:?set SKILD_CERTS to the folder with ca.pem, skild.pem and skild.key}/skild.pem
  skild.key:
    file: ${SKILD_CERTS:?set SKILD_CERTS}/skild.key
  ca.pem:
    file: ${SKILD_CERTS:?set SKILD_CERTS}/ca.pem
