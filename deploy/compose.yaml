# Two cyclesafe replicas over one PostgreSQL store (docs/deploy.md).
#   CYCLESAFE_TOKEN=$(openssl rand -hex 16) docker compose -f deploy/compose.yaml up --build
# Replica 1 answers on 127.0.0.1:8081, replica 2 on 127.0.0.1:8082; put a load balancer in
# front for one address. Both serve the artifacts built into the image (the same set).
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: cyclesafe
      POSTGRES_PASSWORD: cyclesafe
      POSTGRES_DB: cyclesafe
    volumes:
      - store:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "cyclesafe"]
      interval: 2s
      retries: 30

  # Imports the events into PostgreSQL once (the same synthetic events the image's artifacts
  # were trained on, hence the same splits), then exits.
  import:
    # The Dockerfile's base images are build arguments (scripts/docker-smoke.sh makes local ones).
    build: &build
      context: ..
      args:
        BUILD_IMAGE: "${BUILD_IMAGE:-rust:1.95-bookworm}"
        RUNTIME_IMAGE: "${RUNTIME_IMAGE:-debian:bookworm-slim}"
    environment: &store
      CYCLESAFE_STORE_URL: postgres://cyclesafe:cyclesafe@postgres:5432/cyclesafe
    command: ["cyclesafe", "data", "ensure"]
    depends_on:
      postgres: { condition: service_healthy }

  replica-1: &replica
    build: *build
    environment:
      <<: *store
      CYCLESAFE_REPLICA: replica-1
      CYCLESAFE_TOKEN: "${CYCLESAFE_TOKEN:?set CYCLESAFE_TOKEN, which writes need}"
    ports: ["127.0.0.1:8081:8080"]
    depends_on:
      import: { condition: service_completed_successfully }

  replica-2:
    <<: *replica
    environment:
      <<: *store
      CYCLESAFE_REPLICA: replica-2
      CYCLESAFE_TOKEN: "${CYCLESAFE_TOKEN:?set CYCLESAFE_TOKEN, which writes need}"
    ports: ["127.0.0.1:8082:8080"]

volumes:
  store:
