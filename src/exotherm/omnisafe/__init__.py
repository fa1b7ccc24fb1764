"""The OmniSafe 0.5.0 reference backend: the CSTR as an OmniSafe environment, and training in it.

Importable only inside ``.venv-omnisafe`` (Python 3.10, OmniSafe 0.5.0, torch; ``make omnisafe``).
Nothing else in exotherm imports this package, and importing exotherm does not import it: the
main (Python 3.11, JAX) side starts ``.venv-omnisafe/bin/python -m exotherm.omnisafe.train`` as a
subprocess (``exotherm train --backend omnisafe``, :mod:`exotherm.experiments.omnisafe_backend`).

Importing it registers the environment ``UnstableCSTR-v0`` with OmniSafe
(:class:`exotherm.omnisafe.env.CSTROmniSafeEnv`).
"""

try:
    import omnisafe  # noqa: F401
except ImportError as e:  # pragma: no cover - outside .venv-omnisafe
    raise ImportError("exotherm.omnisafe needs OmniSafe 0.5.0 (Python 3.10): run `make omnisafe` and use "
                      ".venv-omnisafe/bin/python") from e

from exotherm.omnisafe.env import OMNISAFE_ENV_ID, CSTROmniSafeEnv, set_default_env

__all__ = ["OMNISAFE_ENV_ID", "CSTROmniSafeEnv", "set_default_env"]
