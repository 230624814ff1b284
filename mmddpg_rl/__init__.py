"""mmddpg_rl: disturbance-robust continuous control on TorchRL.

Keys, signs and protocols follow ``docs/spec.md`` (cited as SPEC §N); see ``docs/design.md`` for the choices
made where the paper is silent.
"""

import atexit as _atexit
import gc as _gc

__version__ = "0.1.0"

# A process that has imported torch, TorchRL and MLflow holds millions of objects, and the
# interpreter's last garbage collections walk all of them at exit: about 3 s of every recipe
# run, paid again by each piece a study starts and each recipe a test runs. Freezing them in
# the last exit handler (registered first, so run last) skips the walk; module teardown
# still runs and closes what is open, and Python never promised to finalize what is left.
_atexit.register(_gc.freeze)
