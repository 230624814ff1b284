"""mmddpg_rl: disturbance-robust continuous control on TorchRL.

Keys, signs and protocols follow ``docs/spec.md`` (cited as SPEC §N); see ``docs/design.md`` for the choices
made where the paper is silent.
"""

__version__ = "0.1.0"
