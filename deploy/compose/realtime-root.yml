# Real-time priority where the rtprio limit of deploy/compose/realtime.yml cannot be had (an
# engine or VM that refuses `--ulimit rtprio` even to root: "error setting rlimit type 14"):
# the bridge and the trajectory run as root in their containers with CAP_SYS_NICE, as they do
# under `armctl up` run by root. Root in the container is the price: use realtime.yml where it works.
#   docker compose -f docker-compose.yml -f deploy/compose/realtime-root.yml up -d
# With RT group scheduling (CONFIG_RT_GROUP_SCHED, as on the compose test's VM) the containers'
# parent group needs real-time time (dockerd --cpu-rt-runtime=600000, or its cpu.rt_runtime_us)
# and each service its cpu_rt_runtime (microseconds of each 1 s); elsewhere Docker refuses
# cpu_rt_runtime: delete those two lines. Check: `docker compose logs motor_bridge | grep FIFO`.
services:
  motor_bridge:
    user: "0"
    cap_add: [SYS_NICE]
    cpu_rt_runtime: 400000
  trajectory:
    user: "0"
    cap_add: [SYS_NICE]
    cpu_rt_runtime: 200000
