"""Time pymdptoolbox's ValueIteration on our Garnet (run by bench_value_iteration.py --toolbox,
in any Python that has numpy, scipy and pymdptoolbox). Prints JSON: iterations, seconds, policy."""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))
import mdptoolbox.mdp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from garnet import garnet  # noqa: E402

S, A = int(sys.argv[1]), int(sys.argv[2])
succ, probs, rewards = garnet(S, A)
t0 = time.perf_counter()
rows = np.repeat(np.arange(S), succ.shape[-1])
P = [sp.csr_matrix((probs[:, a].reshape(-1), (rows, succ[:, a].reshape(-1))), shape=(S, S))
     for a in range(A)]
vi = mdptoolbox.mdp.ValueIteration(P, rewards, 0.99, epsilon=1e-6)
vi.run()
print(json.dumps({"iterations": int(vi.iter), "seconds": time.perf_counter() - t0,
                  "policy": [int(a) for a in vi.policy]}))
