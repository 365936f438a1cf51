# One image for the three services (robot, recognizer, operator). Build from the repo root:
#   docker build -f deploy/Dockerfile -t teleop-har:latest .
# Not built here (no Docker engine on the development machines); see README "What was not exercised".
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1 YOLO_OFFLINE=1 MPLBACKEND=Agg
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY requirements.lock pyproject.toml README.md ./
# the same pip as the Makefile's (the lock was resolved with it)
RUN pip install "pip==26.3" && pip install -r requirements.lock \
    && pip install --no-deps mediapipe==0.10.21 ultralytics==8.4.190
COPY shared ./shared
COPY services ./services
RUN pip install --no-deps --no-build-isolation -e .
# Services reach the router by name inside the compose network; nothing listens but the console.
ENV TELEOP_NET_CONNECT=tcp/zenoh-router:7447
ENTRYPOINT []
CMD ["teleop", "--help"]
