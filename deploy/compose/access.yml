# The router with the access rules of deploy/zenoh/router.json5, the services logged in as the
# `service` role (docs/deployment.md, "Who may move the arm"):
#   docker compose -f docker-compose.yml -f deploy/compose/access.yml up -d
# ARM_CONFIG_DIR (default ./config) must hold zenoh/router.json5, zenoh/users.txt and
# zenoh/client-service.json5 with that user's password, readable by uid 1000 (mode 0600, chown 1000).
x-service-login: &login
  environment:
    ARM_ZENOH_CONFIG: ${ARM_ZENOH_CONFIG:-/etc/hybrid-arm/zenoh/client-service.json5}

services:
  router:
    <<: *login
    command: ["armctl", "router", "--listen", "${ARM_LISTEN:-tcp/0.0.0.0:7447}",
              "--config", "/etc/hybrid-arm/zenoh/router.json5"]
  recorder: *login
  motor_bridge: *login
  kinematics: *login
  trajectory: *login
  world: *login
  supervisor: *login
