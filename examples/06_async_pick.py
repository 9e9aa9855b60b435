"""The pick of 03, with asyncio: the moves awaited, the tool's height printed as it moves.

python examples/06_async_pick.py --connect tcp/127.0.0.1:7447
"""

import asyncio

import numpy as np
from _connect import parse

from hybrid_arm.client import AsyncArm

FRUIT = [0.45, 0.20, 0.35]
ABOVE = [FRUIT[0], FRUIT[1], FRUIT[2] + 0.05]


async def main(connect: str, root: str) -> None:
    async with await AsyncArm.connect(connect, root=root) as arm:
        await arm.enable()
        await arm.home()
        park = (await arm.joints()).position
        family = (await arm.ik(ABOVE, pitch=0.0)).solutions
        await arm.move_joint(family[np.argsort(family[:, 0])[len(family) // 2]], speed_scale=0.5)
        down = await arm.move_linear(FRUIT, speed_scale=0.2, asynchronous=True)
        async for status in down.statuses(timeout=10.0):
            print(f"{status.state} {status.progress:.0%}")
        await arm.move_linear(ABOVE, speed_scale=0.2)
        print("picked; tool at", (await arm.tool()).position.round(4))
        await arm.move_joint(park, speed_scale=0.5)
        await arm.disable()


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0])
    asyncio.run(main(args.connect, args.root))
