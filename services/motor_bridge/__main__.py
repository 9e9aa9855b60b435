"""python -m services.motor_bridge --connect tcp/127.0.0.1:7447 [--sim]"""
import sys

from common.service import run_service, service_parser
from services.motor_bridge.service import NAME, add_arguments, start


#: CPython lets a thread keep the GIL 5 ms while another waits; the bridge's cycle, its
#: simulated drives and the setpoint callbacks share it, so hand it over sooner.
GIL_SWITCH_INTERVAL_S = 0.001


def main(args) -> int:
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    return run_service(NAME, args, start)


if __name__ == "__main__":
    parser = service_parser(NAME, "CiA 402 drives over CANopen: the control loop, arm/state/joints, arm/cmd/**")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
