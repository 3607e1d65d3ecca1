# The service and the simulated plant in one image, run as the non-root user stepagent.
#   docker build -t stepagent .
# The service (the default command), over TLS, its data on a volume:
#   docker run -p 8443:8443 -v stepagent-data:/home/stepagent/var -v "$PWD/certs:/run/certs:ro" \
#     -e STEPAGENT_TLS_CERT=/run/certs/cert.pem -e STEPAGENT_TLS_KEY=/run/certs/key.pem stepagent
# A ready OPC UA test server: the simulated fired heater on 0.0.0.0:4840.
#   docker run -p 4840:4840 -e STEPAGENT_SIM_USERS='{"operator": "change-me"}' stepagent \
#     stepagent sim --host 0.0.0.0 --port 4840
# All three (PostgreSQL, the simulated plant, the service): compose.yaml beside this file.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    STEPAGENT_DATA_DIR=/home/stepagent/var \
    STEPAGENT_SERVICE_PORT=8443 \
    STEPAGENT_LOG_FORMAT=json

RUN useradd --create-home --uid 10001 stepagent \
    && install -d -o stepagent -g stepagent -m 0700 /home/stepagent/var
WORKDIR /app
COPY pyproject.toml README.md ./
COPY agent ./agent
RUN pip install --no-cache-dir .
COPY config ./config

USER stepagent
VOLUME /home/stepagent/var
EXPOSE 8443 4840
# Liveness: the service answers on its loopback (HTTPS when TLS is set). Not the DCS:
# a plant network blip must not get the service restarted (that would stop its tests);
# /api/v1/health says "degraded" for monitoring then.
HEALTHCHECK --interval=30s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-m", "agent.service.probe", "/api/v1/health"]
CMD ["stepagent", "serve", "--host", "0.0.0.0"]
