# The stack on the robot PC: `docker compose up`. One container per service, the same modules and
# arguments as `armctl up` (armctl/stack.py); tests/test_compose.py checks that they agree and runs
# every command here locally (no Docker engine runs in this project's CI).
#
# Profiles (.env sets COMPOSE_PROFILES=hardware):
#   hardware  the motor bridge on SocketCAN can0 (bring it up on the host first, see docs/deployment.md)
#   sim       the motor bridge with simulated drives instead:  COMPOSE_PROFILES=sim docker compose up
# Settings from the environment (or .env): ARM_ROOT, ARM_LISTEN (the router's endpoint), and the
# config files below, which live in ARM_CONFIG_DIR (mounted read-only at /etc/hybrid-arm).
name: hybrid-arm
x-arm: &arm
  build: .
  image: hybrid-arm:latest
  restart: on-failure
  depends_on: [router]
  volumes: ["${ARM_CONFIG_DIR:-./config}:/etc/hybrid-arm:ro"]
  environment: &env
    ARM_MODEL_CONFIG: ${ARM_MODEL_CONFIG:-}
    BRIDGE_CONFIG: ${BRIDGE_CONFIG:-}
    TRAJECTORY_CONFIG: ${TRAJECTORY_CONFIG:-}
    SUPERVISOR_CONFIG: ${SUPERVISOR_CONFIG:-}
    RECORDER_CONFIG: ${RECORDER_CONFIG:-}
    # A client configuration for the services (credentials, TLS) when the router has access
    # rules, e.g. /etc/hybrid-arm/zenoh/client-service.json5: docs/deployment.md.
    ARM_ZENOH_CONFIG: ${ARM_ZENOH_CONFIG:-}
  healthcheck: &health
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 20s

services:
  router:
    <<: *arm
    depends_on: []
    command: ["armctl", "router", "--listen", "${ARM_LISTEN:-tcp/0.0.0.0:7447}"]
    ports: ["7447:7447"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "router", "--connect", "tcp/127.0.0.1:7447"]
  motor_bridge:
    <<: *arm
    profiles: [hardware]
    # SocketCAN: the host's can0 is only visible with host networking; a raw CAN socket needs NET_RAW.
    # From the host's network the router is the published port on 127.0.0.1.
    network_mode: host
    cap_add: [NET_RAW]
    command: ["python", "-m", "services.motor_bridge", "--connect", "tcp/127.0.0.1:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "motor_bridge", "--connect", "tcp/127.0.0.1:7447", "--root", "${ARM_ROOT:-arm}"]
  motor_bridge_sim:
    <<: *arm
    profiles: [sim]
    command: ["python", "-m", "services.motor_bridge", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}", "--sim"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "motor_bridge", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  kinematics:
    <<: *arm
    command: ["python", "-m", "services.kinematics", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "kinematics", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  trajectory:
    <<: *arm
    command: ["python", "-m", "services.trajectory", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "trajectory", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  supervisor:
    <<: *arm
    command: ["python", "-m", "services.supervisor", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "supervisor", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  recorder:
    <<: *arm
    command: ["python", "-m", "services.recorder", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}", "--out", "/logs"]
    volumes: ["${ARM_CONFIG_DIR:-./config}:/etc/hybrid-arm:ro", "logs:/logs"]
    healthcheck:
      <<: *health
      test: ["CMD", "armctl", "health", "recorder", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]

volumes:
  logs:
