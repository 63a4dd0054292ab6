"""A Ray sweep of seeds x gamma x training world (train + evaluate as Ray tasks); the same
as the `cinedrone-sweep` command. On a laptop:

    python python/examples/sweep.py --out sweep --seeds 1,2,3 --gammas 0.3,0.9 --episodes 300

On a cluster (after `ray start --head` on one node and `ray start --address=HEAD:6379` on
the others, each with the package installed, the same RAY_AUTH_TOKEN and --out on a shared
file system):

    python python/examples/sweep.py --out /shared/sweep --address auto
"""

import sys

from cinedrone.sweep import main

if __name__ == "__main__":
    sys.exit(main())
