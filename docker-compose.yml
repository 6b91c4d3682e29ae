# The clinic on one host: PostgreSQL, a Zenoh router, the API, one control core per robot and the live 3D view.
# Every Zenoh session is a client of the router (no multicast across Docker networks). Configured by environment
# only: each ${VAR:-default} below, from the shell or a .env file beside this one; the defaults run as is, but
# POSTGRES_PASSWORD has none: compose refuses to start without it (the database holds the patients' records).
# tests/test_deploy.py checks this file; tests/test_topology.py runs the same topology without Docker.
# Zenoh admits only the clinic's identities: create their credentials once, before the first `up`, with
#   genu zenoh-credentials ./deploy/secrets --core && sudo chown 10001:10001 ./deploy/secrets/*
# (the image's user genu is uid 10001 and reads its own file; README, "Zenoh access").
name: genu

# The genu services share one image, built from the one Dockerfile.
x-genu: &genu
  build: .
  image: genu:${GENU_IMAGE_TAG:-0.1.0}
  init: true # a real PID 1 reaps children and forwards SIGTERM: genu brakes the robot and closes its logs on it
  restart: unless-stopped

# A core is a Zenoh client: it exits (and is restarted) if the router is not there yet. The control thread asks
# for SCHED_FIFO at controlcore.service.REALTIME_PRIORITY; this limit lets the non-root user have it.
x-core: &core
  <<: *genu
  ulimits:
    rtprio: 50
  depends_on:
    zenoh:
      condition: service_healthy
  secrets: [zenoh_core] # each core joins the router as the core identity

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-genu}
      # only on the stack's own network (no published port); no default: a password must be chosen
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD (in .env beside docker-compose.yml) to a password of your own}
      POSTGRES_DB: ${POSTGRES_DB:-genu}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$${POSTGRES_USER}\" -d \"$${POSTGRES_DB}\""]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 10s

  zenoh:
    image: eclipse/zenohd:1.10.2 # the same Zenoh release as eclipse-zenoh in requirements.lock
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    # the dictionary of the clinic's identities; no port published: Zenoh is reachable on the stack's network only
    secrets: [zenoh_users]
    # Listening on 7447 (0x1D17), read from the kernel: the image has no client to probe with. The API opens its
    # one Zenoh session at start and never reopens it, so it must not start before the router listens.
    healthcheck:
      test: ["CMD-SHELL", "grep -Eq ':1D17 [0-9A-F]+:0000 0A ' /proc/net/tcp /proc/net/tcp6"]
      interval: 2s
      timeout: 2s
      retries: 15

  backend:
    <<: *genu
    command: ["genu", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      # a password with URL-reserved characters must be percent-encoded here
      GENU_DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-genu}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/${POSTGRES_DB:-genu}
      GENU_ZENOH_MODE: client
      GENU_ZENOH_CONNECT: tcp/zenoh:7447
      GENU_ZENOH_CREDENTIALS: /run/secrets/zenoh_backend
      GENU_ROBOT: ${GENU_ROBOT:-genu1}
      GENU_ROBOTS: genu1,genu2 # one core-<robot> service each, below
      # the 3D view as the clinicians' browsers reach it (the viewer service's published port)
      GENU_VIEWER_URL: ${GENU_VIEWER_URL:-http://localhost:8080}
      GENU_TOKEN_TTL_S: ${GENU_TOKEN_TTL_S:-28800}
    secrets: [zenoh_backend]
    ports:
      - "${GENU_API_PORT:-8000}:8000"
    depends_on:
      postgres:
        condition: service_healthy
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

  core-genu1:
    <<: *core
    command: ["genu", "core", "--robot", "genu1", "--mode", "client", "--connect", "tcp/zenoh:7447",
              "--log-dir", "/var/lib/genu/logs", "--zenoh-credentials", "/run/secrets/zenoh_core"]
    volumes:
      - core-genu1-logs:/var/lib/genu/logs

  core-genu2:
    <<: *core
    command: ["genu", "core", "--robot", "genu2", "--mode", "client", "--connect", "tcp/zenoh:7447",
              "--log-dir", "/var/lib/genu/logs", "--zenoh-credentials", "/run/secrets/zenoh_core"]
    volumes:
      - core-genu2-logs:/var/lib/genu/logs

  viewer:
    <<: *genu
    command: ["genu", "viewer", "--robot", "${GENU_VIEWER_ROBOT:-genu1}", "--host", "0.0.0.0", "--port", "8080",
              "--mode", "client", "--connect", "tcp/zenoh:7447", "--zenoh-credentials", "/run/secrets/zenoh_viewer"]
    secrets: [zenoh_viewer]
    ports:
      - "${GENU_VIEWER_PORT:-8080}:8080"
    depends_on:
      zenoh:
        condition: service_healthy

volumes:
  pgdata:
  core-genu1-logs: # the flight recorders: each core's session logs outlive its container
  core-genu2-logs:

# the clinic's Zenoh identities (genu zenoh-credentials DIR --core): the router's dictionary and one
# user:password file per service; GENU_ZENOH_SECRETS names another folder. The bedside file is for genu estop.
secrets:
  zenoh_users:
    file: ${GENU_ZENOH_SECRETS:-./deploy/secrets}/users
  zenoh_backend:
    file: ${GENU_ZENOH_SECRETS:-./deploy/secrets}/backend
  zenoh_core:
    file: ${GENU_ZENOH_SECRETS:-./deploy/secrets}/core
  zenoh_viewer:
    file: ${GENU_ZENOH_SECRETS:-./deploy/secrets}/viewer
