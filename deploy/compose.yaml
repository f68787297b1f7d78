# bobmimic in containers: a Zenoh router, the learner, the curriculum service, the evaluator,
# N actors and Prometheus. From the repository root:
#   deploy/ci-prepare.sh                                    # once: Docker, images, secrets
#   docker compose -f deploy/compose.yaml up -d --scale actor=N
# Knobs are in deploy/.env. Works with the compose v2 plugin and Debian's docker-compose 1.29
# (deploy/compose.sh picks whichever is installed).
#
# Only two ports reach the host: the router's (7447, what actors on other machines and
# `bobmimic metrics` connect to) and Prometheus's (9090, on 127.0.0.1 by default). Services
# find each other by name on the `bus` network; every service serves /metrics on 9100 inside it.

x-bobmimic: &bobmimic
  image: ${BOBMIMIC_IMAGE:-bobmimic:latest}
  build: { context: .., dockerfile: deploy/Dockerfile }
  init: true                      # a real PID 1: signals reach the service, zombies are reaped
  restart: unless-stopped
  user: "10001:10001"
  read_only: true
  tmpfs: [/tmp]
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  networks: [bus]
  depends_on:
    router: { condition: service_healthy }
  healthcheck:
    test: ["CMD", "bobmimic-healthcheck", "http://127.0.0.1:9100/metrics"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 120s

x-env: &env
  BOBMIMIC_ASSETS: /assets
  # The Zenoh user is the role: the router's access control grants rights by user name.
  BOBMIMIC_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password
  # Signs and checks weights, curriculum and run config (HMAC) where set, from the shell or
  # deploy/.env (plain KEY=value: compose runs no $(...) there): the key's value itself, e.g.
  # echo "BOBMIMIC_SIGNING_KEY=$(cat deploy/.secrets/signing-key)" >> deploy/.env. Empty: no signing.
  BOBMIMIC_SIGNING_KEY: ${BOBMIMIC_SIGNING_KEY:-}
  OMP_NUM_THREADS: "1"
  MKL_NUM_THREADS: "1"
  OPENBLAS_NUM_THREADS: "1"

x-assets: &assets "${BOBMIMIC_ASSETS_HOST:-../../shared/assets}:/assets:ro"

services:
  router:
    # The public eclipse/zenoh image by default; ROUTER_IMAGE=bobmimic:latest runs the same
    # command with `bobmimic router` (the eclipse-zenoh wheel), for machines without a registry.
    image: ${ROUTER_IMAGE:-eclipse/zenoh:1.10.2}
    command: ["--config", "/etc/zenoh/router.json", "--listen", "tcp/0.0.0.0:7447"]
    init: true
    restart: unless-stopped
    user: "10001:10001"
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    networks: [bus]
    cpu_shares: 2048   # CPU weight (an actor has 1024): every message crosses the router
    ports: ["${ROUTER_BIND:-0.0.0.0}:${ROUTER_PORT:-7447}:7447"]
    volumes: ["${ROUTER_CONFIG:-./zenoh/router.json}:/etc/zenoh/router.json:ro"]
    secrets: [zenoh-users]
    healthcheck:
      # bobmimic-healthcheck in our image, busybox nc in eclipse/zenoh's
      test: ["CMD-SHELL", "bobmimic-healthcheck 127.0.0.1:7447 2>/dev/null || nc -z 127.0.0.1 7447"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 30s

  learner:
    <<: *bobmimic
    command:
      - learner
      - --connect=tcp/router:7447
      - --run=${BOBMIMIC_RUN:-compose}
      - --run-dir=/runs/${BOBMIMIC_RUN:-compose}
      - --motion=${BOBMIMIC_MOTION:-walk}
      - --metrics-port=9100
      - --threads=${LEARNER_THREADS:-1}
      - --batch=${LEARNER_BATCH:-8192}
      - --checkpoint-every=${LEARNER_CHECKPOINT_EVERY:-10}
    environment:
      <<: *env
      BOBMIMIC_ZENOH_USER: learner
      OMP_NUM_THREADS: ${LEARNER_THREADS:-1}
      MKL_NUM_THREADS: ${LEARNER_THREADS:-1}
      OPENBLAS_NUM_THREADS: ${LEARNER_THREADS:-1}
    volumes: [*assets, "runs:/runs"]
    secrets: [{ source: learner-password, target: zenoh-password }]
    stop_grace_period: 60s        # the learner checkpoints on SIGTERM
    # CPU weight against the actors (1024 each) when cores are oversubscribed: the one learner
    # must keep up with all of them, or their chunks go stale and are dropped. (A literal:
    # docker-compose 1.29 rejects an interpolated number here.)
    cpu_shares: 4096

  curriculum:
    <<: *bobmimic
    command:
      - curriculum
      - --connect=tcp/router:7447
      - --run=${BOBMIMIC_RUN:-compose}
      - --run-dir=/runs/${BOBMIMIC_RUN:-compose}
      - --metrics-port=9100
    environment:
      <<: *env
      BOBMIMIC_ZENOH_USER: curriculum
    volumes: [*assets, "runs:/runs"]
    secrets: [{ source: curriculum-password, target: zenoh-password }]

  evaluator:
    <<: *bobmimic
    command:
      - evaluator
      - --connect=tcp/router:7447
      - --run=${BOBMIMIC_RUN:-compose}
      - --run-dir=/runs/${BOBMIMIC_RUN:-compose}
      - --metrics-port=9100
      - --episodes=${EVAL_EPISODES:-4}
      - --every-seconds=${EVAL_EVERY_SECONDS:-60}
    cpu_shares: 512    # evaluation may lag behind; training should not
    environment:
      <<: *env
      BOBMIMIC_ZENOH_USER: evaluator
    volumes: [*assets, "runs:/runs"]
    secrets: [{ source: evaluator-password, target: zenoh-password }]

  actor:
    # Stateless and scaled: --scale actor=N. No container_name and no host port, so replicas
    # never clash; Prometheus finds them all through the DNS name `actor`.
    <<: *bobmimic
    command:
      - actor
      - --connect=tcp/router:7447
      - --run=${BOBMIMIC_RUN:-compose}
      - --envs=${ACTOR_ENVS:-32}
      - --metrics-port=9100
    environment:
      <<: *env
      BOBMIMIC_ZENOH_USER: actor
    volumes: [*assets]
    secrets: [{ source: actor-password, target: zenoh-password }]

  prometheus:
    # prom/prometheus by default; PROMETHEUS_IMAGE=bobmimic-prometheus:latest is the same
    # Prometheus built by deploy/build.sh from Debian's package.
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=${PROMETHEUS_RETENTION:-15d}
    restart: unless-stopped
    user: "65534:65534"
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    networks: [bus]
    ports: ["${PROMETHEUS_BIND:-127.0.0.1}:${PROMETHEUS_PORT:-9090}:9090"]
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus:/prometheus
    healthcheck:
      # busybox wget in prom/prometheus, Python in the locally built image
      test:
        - CMD-SHELL
        - >-
          wget -q -O /dev/null http://127.0.0.1:9090/-/healthy 2>/dev/null ||
          python3 -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9090/-/healthy', timeout=3)"
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

networks:
  bus: {}

volumes:
  runs: {}          # run directories: the learner's checkpoints, curriculum state, evaluator history
  prometheus: {}    # Prometheus's time series

# Generated by deploy/make-secrets.sh into deploy/.secrets (never committed).
secrets:
  zenoh-users: { file: ./.secrets/zenoh-users }
  learner-password: { file: ./.secrets/learner-password }
  curriculum-password: { file: ./.secrets/curriculum-password }
  evaluator-password: { file: ./.secrets/evaluator-password }
  actor-password: { file: ./.secrets/actor-password }
