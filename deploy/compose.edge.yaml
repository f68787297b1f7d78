# Actors on another machine, behind their own Zenoh router that meshes with the main router over
# TCP. Only the edge router talks to the main machine (one connection, authenticated as `edge`);
# the actors here talk only to it, on this machine's own network. On the other machine, with the
# image loaded (docker save | docker load) and the main machine's deploy/.secrets copied over:
#   MAIN_ROUTER=tcp/MAIN_HOST:7447 \
#     docker compose -f deploy/compose.edge.yaml -p bobmimic-edge up -d --scale actor=N
# Knobs come from deploy/.env like compose.yaml's. Always pass -p bobmimic-edge: .env names the
# main project, and sharing its name would make each file's containers the other's "orphans".

services:
  edge-router:
    image: ${ROUTER_IMAGE:-eclipse/zenoh:1.10.2}
    command:
      - --config
      - /etc/zenoh/edge-router.json
      - --listen
      - tcp/0.0.0.0:7447
      - --connect
      - ${MAIN_ROUTER:-tcp/host.docker.internal:7447}
    # host.docker.internal: the main router's published port when both run on one machine
    extra_hosts: ["host.docker.internal:host-gateway"]
    init: true
    restart: unless-stopped
    user: "10001:10001"
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    networks: [edge]
    environment:
      BOBMIMIC_ZENOH_USER: edge
      BOBMIMIC_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password
    volumes: ["${EDGE_ROUTER_CONFIG:-./zenoh/edge-router.json}:/etc/zenoh/edge-router.json:ro"]
    secrets: [edge-users, { source: edge-password, target: zenoh-password }]
    healthcheck:
      test: ["CMD-SHELL", "bobmimic-healthcheck 127.0.0.1:7447 2>/dev/null || nc -z 127.0.0.1 7447"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 30s

  actor:
    image: ${BOBMIMIC_IMAGE:-bobmimic:latest}
    command:
      - actor
      - --connect=tcp/edge-router:7447
      - --run=${BOBMIMIC_RUN:-compose}
      - --envs=${ACTOR_ENVS:-32}
      - --metrics-port=9100
    init: true
    restart: unless-stopped
    user: "10001:10001"
    read_only: true
    tmpfs: [/tmp]
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    networks: [edge]
    depends_on:
      edge-router: { condition: service_healthy }
    environment:
      BOBMIMIC_ASSETS: /assets
      BOBMIMIC_ZENOH_USER: actor
      BOBMIMIC_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password
      BOBMIMIC_SIGNING_KEY: ${BOBMIMIC_SIGNING_KEY:-}  # the main machine's, where it signs
      OMP_NUM_THREADS: "1"
      MKL_NUM_THREADS: "1"
      OPENBLAS_NUM_THREADS: "1"
    volumes: ["${BOBMIMIC_ASSETS_HOST:-../../shared/assets}:/assets:ro"]
    secrets: [{ source: actor-password, target: zenoh-password }]
    healthcheck:
      test: ["CMD", "bobmimic-healthcheck", "http://127.0.0.1:9100/metrics"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 120s

networks:
  edge: {}

secrets:
  edge-users: { file: ./.secrets/edge-users }
  edge-password: { file: ./.secrets/edge-password }
  actor-password: { file: ./.secrets/actor-password }
