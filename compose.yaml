# PostgreSQL, the simulated fired heater and the service together, as a site runs them:
#   mkdir -p certs && openssl req -x509 -newkey rsa:2048 -nodes -days 365 \
#     -subj /CN=localhost -addext subjectAltName=DNS:localhost \
#     -keyout certs/key.pem -out certs/cert.pem && sudo chown 10001 certs/key.pem
#   printf 'POSTGRES_PASSWORD=%s\nOPCUA_PASSWORD=%s\n' "$(openssl rand -hex 16)" \
#     "$(openssl rand -hex 16)" > .env
#   docker compose up --build
# Then https://localhost:8443/ (user admin; its first password:
#   docker compose exec service cat /home/stepagent/var/service/admin-password).
# The key stays 0600, owned by the image's user (uid 10001). A site adds the names its
# clients use: STEPAGENT_SERVICE_HOSTS='["stepagent.unit-a.example"]' in .env.
name: stepagent

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: stepagent
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      POSTGRES_DB: stepagent
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "stepagent", "-d", "stepagent"]
      interval: 5s
      timeout: 3s
      retries: 20

  sim:
    build: .
    command: ["stepagent", "sim", "--host", "0.0.0.0", "--port", "4840"]
    environment:
      STEPAGENT_SIM_USERS: '{"operator": "${OPCUA_PASSWORD:?set OPCUA_PASSWORD in .env}"}'
    volumes:
      # its certificate (generated on first start), trusted by the service below
      - sim-pki:/home/stepagent/var/sim/pki
    healthcheck:  # an OPC UA server, not the HTTP service of the image's own check
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 4840), 3)"]
      interval: 10s
      timeout: 5s
      retries: 10

  service:
    build: .
    command: ["stepagent", "serve", "--host", "0.0.0.0"]
    environment:
      STEPAGENT_INSTANCE: unit-a
      STEPAGENT_DATABASE_URL: postgresql+psycopg://stepagent:${POSTGRES_PASSWORD}@postgres:5432/stepagent
      STEPAGENT_DCS_ENDPOINT: opc.tcp://sim:4840/stepagent/sim
      STEPAGENT_OPCUA_PASSWORD: ${OPCUA_PASSWORD}
      STEPAGENT_SERVICE_PORT: "8443"
      STEPAGENT_SERVICE_HOSTS: ${STEPAGENT_SERVICE_HOSTS:-[]}
      STEPAGENT_TLS_CERT: /run/certs/cert.pem
      STEPAGENT_TLS_KEY: /run/certs/key.pem
    ports:
      - "8443:8443"
    volumes:
      - service-data:/home/stepagent/var
      - sim-pki:/home/stepagent/var/pki/trusted:ro
      - ./certs:/run/certs:ro
    depends_on:
      postgres:
        condition: service_healthy
      sim:
        condition: service_healthy

volumes:
  postgres-data:
  service-data:
  sim-pki:
