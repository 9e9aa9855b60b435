# The stack on the robot PC: `docker compose up` (Compose v2) or `docker-compose up` (v1.29, Debian
# 12's package). One container per service, the same modules and arguments as `armctl up`
# (armctl/stack.py); tests/test_compose.py checks that they agree, and `make test-compose` runs this
# file on a real Docker engine (tests/compose/).
#
# Settings from the environment (or .env, which names the project and picks the drives):
#   ARM_BRIDGE_ARGS  empty: the motor bridge on SocketCAN can0 (bring it up on the host first, see
#                    docs/deployment.md); `--sim`: simulated drives instead:
#                        ARM_BRIDGE_ARGS=--sim docker compose up
#   ARM_ROOT, ARM_LISTEN (the router's endpoint), ARM_PORT (the published port, default 7447), and
#   the config files below, which live in ARM_CONFIG_DIR (mounted read-only at /etc/hybrid-arm).
# No top-level `name:` (Compose v1 refuses it): COMPOSE_PROJECT_NAME in .env names the project.
# Stop order, as `armctl up`'s (reverse of its start order): the supervisor first, then trajectory
# and kinematics, the motor bridge, the recorder, the router last (the depends_on chain below);
# each has stop_grace_period (10 s; armctl up: STOP_GRACE_S, 5 s) to close before it is killed.
# The motor bridge runs on the host's network (can0) and reaches the router at its fixed address on
# the stack's network, ARM_ROUTER_IP in ARM_SUBNET (change both if that subnet is in use on the
# robot PC): not through the published port, whose userland proxy (docker-proxy) stalled the
# bridge's 500 Hz link past its 400 ms lease even on a quiet machine (docs/deployment.md).
# Real-time priority for the bridge's cycle and the trajectory stream: deploy/compose/realtime.yml.
# Access rules on the router: deploy/compose/access.yml. Both in docs/deployment.md.
x-arm: &arm
  build: .
  image: hybrid-arm:latest
  # As `armctl up`: a failed service is restarted, at most 5 times (Docker counts restarts in a
  # row for this container, armctl up counts 5 failures within 60 s: see docs/deployment.md).
  restart: on-failure:5
  stop_grace_period: 10s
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
    # Each check is a Python process (`armctl health`, 0.7-0.8 s of CPU on two or three threads,
    # up to 3 s of wall time on a loaded 2-core PC): seven every 10 s kept one running nearly all
    # the time, about half a core. Every 30 s (the router's every 10 s: the others wait for it),
    # a container shows healthy at its first check, 30 s after its start.
    # At nice +10 from the service's priority: a check never takes the CPU from the 500 Hz loop
    # (six at once, at the services' priority, made their tokens lapse on a loaded 2-core PC).
    interval: 30s
    timeout: 10s
    retries: 3
    start_period: 60s

services:
  router:
    <<: *arm
    command: ["armctl", "router", "--listen", "${ARM_LISTEN:-tcp/0.0.0.0:7447}"]
    ports: ["${ARM_PORT:-7447}:7447"]
    networks:
      default: {ipv4_address: "${ARM_ROUTER_IP:-172.30.147.2}"}
    # Every message passes through the router: twice a container's default CPU weight (1024).
    cpu_shares: 2048
    healthcheck:
      <<: *health
      interval: 10s
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "router", "--connect", "tcp/127.0.0.1:7447"]
  recorder:
    <<: *arm
    depends_on: &after-router
      # Ready, not only started: a service that finds no router exits (and would be restarted).
      router: {condition: service_healthy}
    command: ["python", "-m", "services.recorder", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}", "--out", "/logs"]
    volumes: ["${ARM_CONFIG_DIR:-./config}:/etc/hybrid-arm:ro", "logs:/logs"]
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "recorder", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  motor_bridge:
    <<: *arm
    depends_on:
      <<: *after-router
      recorder: {condition: service_started}
    # SocketCAN: the host's can0 is only visible with host networking; a raw CAN socket needs no
    # capability. From the host's network the router is its address on the stack's network (the
    # host routes to it directly), not the published port's proxy.
    # A string, so that ARM_BRIDGE_ARGS may add arguments (--sim) or none.
    network_mode: host
    # Each container is its own CPU group, weighed alike (1024) whatever runs in it: under
    # contention the 500 Hz loop would get a container's share, no more than a health check's.
    cpu_shares: 4096
    command: "python -m services.motor_bridge --connect tcp/${ARM_ROUTER_IP:-172.30.147.2}:7447 --root ${ARM_ROOT:-arm} ${ARM_BRIDGE_ARGS:-}"
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "motor_bridge", "--connect", "tcp/${ARM_ROUTER_IP:-172.30.147.2}:7447", "--root", "${ARM_ROOT:-arm}"]
  world:
    <<: *arm
    depends_on:
      <<: *after-router
      recorder: {condition: service_started}
    # The obstacles (docs/world.md). ARM_WORLD: a world file in ARM_CONFIG_DIR, e.g.
    # /etc/hybrid-arm/world.toml; empty: an empty world (add obstacles with `armctl world`).
    environment:
      <<: *env
      ARM_WORLD: ${ARM_WORLD:-}
    command: ["python", "-m", "services.world", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "world", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  kinematics:
    <<: *arm
    depends_on:
      <<: *after-router
      recorder: {condition: service_started}
      motor_bridge: {condition: service_started}
    command: ["python", "-m", "services.kinematics", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "kinematics", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  trajectory:
    <<: *arm
    depends_on:
      <<: *after-router
      recorder: {condition: service_started}
      motor_bridge: {condition: service_started}
      world: {condition: service_started}
    command: ["python", "-m", "services.trajectory", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "trajectory", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
  supervisor:
    <<: *arm
    depends_on:
      <<: *after-router
      recorder: {condition: service_started}
      motor_bridge: {condition: service_started}
      kinematics: {condition: service_started}
      trajectory: {condition: service_started}
    command: ["python", "-m", "services.supervisor", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]
    healthcheck:
      <<: *health
      test: ["CMD", "nice", "-n", "10", "armctl", "health", "supervisor", "--connect", "tcp/router:7447", "--root", "${ARM_ROOT:-arm}"]

networks:
  default:
    ipam:
      config: [{subnet: "${ARM_SUBNET:-172.30.147.0/24}"}]
volumes:
  logs:
