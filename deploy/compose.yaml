# The containerised demo: the official zenoh router and the three services in client mode.
#   docker compose -f deploy/compose.yaml up --build
#   open http://127.0.0.1:8080/   (operator console)
# tests/deploy/test_compose.py parses this file, checks every command is a valid `teleop`
# invocation and runs those same commands as local processes against an embedded router.
name: teleop

x-service: &service
  image: teleop-har:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  depends_on: [zenoh-router]   # the services also retry until the router answers
  environment:
    TELEOP_NET_SESSION_ID: default

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["--no-multicast-scouting", "-l", "tcp/[::]:7447"]
    restart: unless-stopped

  robot:
    <<: *service
    command: ["teleop", "robot", "--connect", "tcp/zenoh-router:7447"]

  recognizer:
    <<: *service
    command: ["teleop", "recognizer", "--connect", "tcp/zenoh-router:7447"]

  operator:
    <<: *service
    command: ["teleop", "operator", "--connect", "tcp/zenoh-router:7447", "--source", "synthetic",
              "--loop", "--wait-for", "recognizer,robot", "--console", "--console-host", "0.0.0.0",
              "--console-port", "8080"]
    ports: ["127.0.0.1:8080:8080"]
