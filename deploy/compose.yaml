# skild as a service: a model server, a learner and two actors in containers on one host.
#
#   deploy/up.sh                      # build the image (deploy/build-image.sh) and start it all
#   docker-compose -f deploy/compose.yaml up --abort-on-container-exit --exit-code-from learner
#
# actor-shm shares the learner's IPC and PID namespaces and its /tmp, so it ships transitions
# over iceoryx2 shared memory; actor-grpc reaches the learner over the compose network, as an
# actor on another host would. Both load weights from the model server.
# Settings (environment variables, defaults after `:-`):
#   SKILD_IMAGE image tag · SKILD_ENV env id · SKILD_STEPS env steps · SKILD_SEED · SKILD_GRAPHS
#   learned|ground-truth · SKILD_CONFIG_DIR host folder mounted at /configs · SKILD_CONFIG file in
#   it · SKILD_RUNS host folder for the run directory · SKILD_STREAMS actors × envs per actor ·
#   SKILD_STATS_PORT / SKILD_METRICS_PORT / SKILD_MODEL_PORT host ports (loopback only).
# Live stats: skild stats --addr 127.0.0.1:${SKILD_STATS_PORT:-50052} --watch
version: "2.4"

services:
  model-server:
    image: ${SKILD_IMAGE:-skild:latest}
    command: ["model-server", "--addr", "0.0.0.0:50061"]
    ports:
      - "127.0.0.1:${SKILD_MODEL_PORT:-50061}:50061"

  learner:
    image: ${SKILD_IMAGE:-skild:latest}
    depends_on: [model-server]
    ipc: shareable
    shm_size: 1g
    volumes:
      - ${SKILD_CONFIG_DIR:-../configs}:/configs:ro
      - ${SKILD_RUNS:-/tmp/skild-runs/compose}:/runs
      - iceoryx:/tmp
    command:
      - learner
      - --run-dir=/runs/learner
      - --resume-if-exists
      - --ingest-addr=0.0.0.0:50051
      - --stats-addr=0.0.0.0:50052
      - --metrics-addr=0.0.0.0:9090
      - --iceoryx-run=compose
      - --model-server=model-server:50061
      - --streams=${SKILD_STREAMS:-40}
      - --config=/configs/${SKILD_CONFIG:-laptop.toml}
      - --env=${SKILD_ENV:-installing_printer}
      - --steps=${SKILD_STEPS:-100000}
      - --seed=${SKILD_SEED:-0}
      - --graphs=${SKILD_GRAPHS:-learned}
    ports:
      - "127.0.0.1:${SKILD_STATS_PORT:-50052}:50052"
      - "127.0.0.1:${SKILD_METRICS_PORT:-9090}:9090"

  actor-shm:
    image: ${SKILD_IMAGE:-skild:latest}
    depends_on: [learner]
    ipc: "service:learner"
    pid: "service:learner"
    volumes:
      - ${SKILD_CONFIG_DIR:-../configs}:/configs:ro
      - iceoryx:/tmp
    command:
      - actor
      - --id=0
      - --transport=iceoryx
      - --iceoryx-run=compose
      - --model-server=model-server:50061
      - --config=/configs/${SKILD_CONFIG:-laptop.toml}
      - --env=${SKILD_ENV:-installing_printer}
      - --steps=${SKILD_STEPS:-100000}
      - --seed=${SKILD_SEED:-0}
      - --graphs=${SKILD_GRAPHS:-learned}

  actor-grpc:
    image: ${SKILD_IMAGE:-skild:latest}
    depends_on: [learner]
    volumes:
      - ${SKILD_CONFIG_DIR:-../configs}:/configs:ro
    command:
      - actor
      - --id=1
      - --transport=grpc
      - --learner=learner:50051
      - --model-server=model-server:50061
      - --config=/configs/${SKILD_CONFIG:-laptop.toml}
      - --env=${SKILD_ENV:-installing_printer}
      - --steps=${SKILD_STEPS:-100000}
      - --seed=${SKILD_SEED:-0}
      - --graphs=${SKILD_GRAPHS:-learned}

volumes:
  iceoryx:
