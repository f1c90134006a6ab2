"""The batch step releases the GIL: another Python thread runs while the engine steps."""

import sys
import threading
import time

import numpy as np

import coopmerge


def test_vector_step_lets_other_threads_run():
    envs = coopmerge.MergeVectorEnv(4096)
    envs.reset(seed=0)
    actions = np.full(4096, 3)
    ready = threading.Event()
    stepping = True
    ran_while_stepping = 0

    def counter():
        nonlocal ran_while_stepping
        ready.set()
        while stepping:
            ran_while_stepping += 1
            time.sleep(0)  # hand the GIL back at once, so the stepping thread never waits on it

    old = sys.getswitchinterval()
    # With a 10 s switch interval the interpreter never takes the GIL from this thread by
    # itself: the counter runs during the steps only if `step` lets go of the GIL.
    sys.setswitchinterval(10.0)
    try:
        t = threading.Thread(target=counter)
        t.start()
        ready.wait()
        for _ in range(60):
            envs.step(actions)
        counted = ran_while_stepping
        stepping = False
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert counted > 0
