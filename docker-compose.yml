# The stack on the robot PC: `docker compose up`. Router, bridge, kinematics, trajectory, supervisor
# and the recorder (logs on the `logs` volume); the deployment issue adds health checks and the CAN rights.
# The same services and commands as `armctl up` (armctl/stack.py); tests/test_compose.py checks it.
name: hybrid-arm
x-arm: &arm
  build: .
  image: hybrid-arm:latest
  restart: on-failure
  environment:
    ARM_MODEL_CONFIG: ${ARM_MODEL_CONFIG:-}

services:
  router:
    <<: *arm
    command: ["armctl", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
  motor_bridge:
    <<: *arm
    # SocketCAN can0 needs host networking and NET_ADMIN/NET_RAW: the deployment issue adds them
    # and a `sim` profile with --sim.
    command: ["python", "-m", "services.motor_bridge", "--connect", "tcp/router:7447", "--root", "arm"]
    depends_on: [router]
  kinematics:
    <<: *arm
    command: ["python", "-m", "services.kinematics", "--connect", "tcp/router:7447", "--root", "arm"]
    depends_on: [router]
  trajectory:
    <<: *arm
    command: ["python", "-m", "services.trajectory", "--connect", "tcp/router:7447", "--root", "arm"]
    depends_on: [router]
  supervisor:
    <<: *arm
    command: ["python", "-m", "services.supervisor", "--connect", "tcp/router:7447", "--root", "arm"]
    depends_on: [router]
  recorder:
    <<: *arm
    command: ["python", "-m", "services.recorder", "--connect", "tcp/router:7447", "--root", "arm", "--out", "/logs"]
    depends_on: [router]
    volumes: ["logs:/logs"]

volumes:
  logs:
