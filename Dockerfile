# A ready OPC UA test server: the simulated fired heater on 0.0.0.0:4840.
#   docker build -t stepagent .
#   docker run -p 4840:4840 -e STEPAGENT_SIM_USERS='{"operator": "change-me"}' stepagent
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    STEPAGENT_DATA_DIR=/home/stepagent/var \
    STEPAGENT_LOG_FORMAT=json

RUN useradd --create-home --uid 10001 stepagent
WORKDIR /app
COPY pyproject.toml README.md ./
COPY agent ./agent
RUN pip install --no-cache-dir .
COPY config ./config

USER stepagent
EXPOSE 4840
CMD ["stepagent", "sim", "--host", "0.0.0.0", "--port", "4840"]
