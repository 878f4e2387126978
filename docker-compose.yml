# The full SGNav loop in containers: a Zenoh router, the grounding server, the simulator and the controller.
#   docker compose up --build            # CPU: lite grounding backend, one seeded Task-1 episode
#   docker compose --profile gpu up      # adds the hf (GroundingDINO + CLIP) grounding server on a GPU
# Compose v2 or docker-compose 1.29 (which builds with BuildKit only when COMPOSE_DOCKER_CLI_BUILD=1
# DOCKER_BUILDKIT=1 are set); the project name is the folder's unless -p/COMPOSE_PROJECT_NAME say otherwise.
# Environment: SGNAV_IMAGE (image of the CPU services, default sgnav:latest), SGNAV_ZENOH_PORT and
# SGNAV_GROUNDING_PORT (host ports, on 127.0.0.1, of the router and the grounding server; default 7447, 8000).
# The service commands are the ones `sgnav up` starts on loopback (built by sgnav/loop.py from
# services/deploy/loop.yaml); tests/test_deploy_compose.py keeps the two in step, and tests/test_deploy_docker.py
# builds the image and runs this file (with tests/data/compose.test.yml) for one episode.

x-sgnav-image: &sgnav-image
  image: ${SGNAV_IMAGE:-sgnav:latest}
  build:
    context: .
    dockerfile: services/docker/Dockerfile

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    # The image's entrypoint is zenohd: `command` holds zenohd's arguments. The REST plugin listens on the
    # container's loopback only (the health check below), never on the compose network: its puts are
    # unauthenticated.
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./services/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      # External vehicles join the bus here (loopback only; widen deliberately).
      - "127.0.0.1:${SGNAV_ZENOH_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/router/local"]
      interval: 5s
      timeout: 3s
      retries: 12
    restart: unless-stopped

  grounding:
    <<: *sgnav-image
    command: ["sgnav", "serve", "--host", "0.0.0.0", "--port", "8000", "--backend", "lite", "--zenoh", "--connect", "tcp/zenoh-router:7447"]
    ports:
      - "127.0.0.1:${SGNAV_GROUNDING_PORT:-8000}:8000"
    depends_on:
      zenoh-router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, httpx; sys.exit(httpx.get('http://127.0.0.1:8000/readyz').status_code != 200)"]
      interval: 5s
      timeout: 3s
      retries: 24
      start_period: 10s
    restart: unless-stopped

  sim:
    <<: *sgnav-image
    command: ["sgnav", "sim", "run", "--vehicle", "asv0", "--task", "1", "--layout", "A", "--distractors", "none", "--seed", "7", "--mode", "lockstep", "--rate-hz", "10", "--camera-width", "640", "--camera-height", "480", "--encoding", "rgb8", "--episodes", "1", "--connect", "tcp/zenoh-router:7447"]
    depends_on:
      zenoh-router:
        condition: service_healthy
    restart: on-failure

  controller:
    <<: *sgnav-image
    command: ["sgnav", "control", "run", "--description", "Go to the magenta target point.", "--vehicle", "asv0", "--grounding", "http://grounding:8000", "--method", "sgnav", "--seed", "0", "--rate-hz", "10", "--refresh-every", "5", "--safe-stop-after-s", "3", "--lockstep", "--connect", "tcp/zenoh-router:7447"]
    depends_on:
      grounding:
        condition: service_healthy
      sim:
        condition: service_started
    restart: on-failure
    stop_grace_period: 10s

  # GPU profile: GroundingDINO + CLIP through transformers, weights from a mounted model cache
  # (fill it once with `sgnav models download --cache-dir ./models` on a machine with internet).
  grounding-gpu:
    image: sgnav:gpu
    build:
      context: .
      dockerfile: services/docker/Dockerfile
      args:
        TORCH_INDEX: https://download.pytorch.org/whl/cu128
    profiles: ["gpu"]
    command: ["sgnav", "serve", "--host", "0.0.0.0", "--port", "8000", "--backend", "hf", "--zenoh", "--connect", "tcp/zenoh-router:7447"]
    volumes:
      - ${SGNAV_MODEL_CACHE:-./models}:/models
    ports:
      - "127.0.0.1:8001:8000"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]
    depends_on:
      zenoh-router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, httpx; sys.exit(httpx.get('http://127.0.0.1:8000/readyz').status_code != 200)"]
      interval: 10s
      timeout: 5s
      retries: 30
      start_period: 60s
    restart: unless-stopped
