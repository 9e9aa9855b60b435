# Real-time priority for the motor bridge's 500 Hz cycle (SCHED_FIFO 20, bridge.toml
# `realtime_priority`) and the trajectory's setpoint stream (SCHED_FIFO 10), on the robot PC:
#   docker compose -f docker-compose.yml -f deploy/compose/realtime.yml up -d
# Without it every container runs them at normal priority and says so in its log, once:
# "SCHED_FIFO refused: Operation not permitted" (docs/deployment.md, "Real-time priority").
#
# The services run as the image's user `arm` (uid 1000), not root, so what grants the priority is
# the rtprio resource limit (RLIMIT_RTPRIO: SCHED_FIFO up to this priority for any user), not a
# capability: cap_add SYS_NICE only reaches a process running as root (user: "0"), like NET_RAW.
#
# Kernels built with RT group scheduling (CONFIG_RT_GROUP_SCHED, `ls /sys/fs/cgroup/cpu.rt_runtime_us`
# on cgroup v1) give containers no real-time time by default: there, also start dockerd with
# --cpu-rt-runtime=950000 and uncomment cpu_rt_runtime below (microseconds per 1 s period).
# Debian's and Ubuntu's stock kernels do not have it: leave it commented (Docker refuses it there).
services:
  motor_bridge:
    ulimits:
      rtprio: 20
    # cpu_rt_runtime: 400000
  trajectory:
    ulimits:
      rtprio: 10
    # cpu_rt_runtime: 200000
