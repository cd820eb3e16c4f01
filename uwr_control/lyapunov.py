"""The Lyapunov matrix of the NPC error dynamics, eq. (19)-(20)."""

import numpy as np

from uwr_control.errors import ConfigError
from uwr_msgs_json.parameters import require_positive

__all__ = ['error_dynamics_matrix', 'solve_lyapunov', 'npc_lyapunov_matrix']


def error_dynamics_matrix(h: float) -> np.ndarray:
    """Return Lambda = [[0, 1], [-2/h^2, -2/h]] of eq. (19) for prediction interval h [s]."""
    h = require_positive('h', h, ConfigError)
    return np.array([[0.0, 1.0], [-2.0 / h ** 2, -2.0 / h]])


def solve_lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Return P = P^T solving A^T P + P A = -Q for a Hurwitz A (Kronecker form)."""
    a = np.asarray(a, dtype=float)
    q = np.asarray(q, dtype=float)
    n = a.shape[0]
    if a.shape != (n, n) or q.shape != (n, n):
        raise ConfigError(f'A and Q must be square and the same size, got {a.shape} and {q.shape}')
    if not np.all(np.isfinite(q)) or not np.allclose(q, q.T):
        raise ConfigError('Q must be finite and symmetric')
    if np.any(np.linalg.eigvalsh(q) <= 0.0):
        raise ConfigError('Q must be positive definite')
    eye = np.eye(n)
    # vec(A^T P + P A) = (I kron A^T + A^T kron I) vec(P), column-major vec.
    system = np.kron(eye, a.T) + np.kron(a.T, eye)
    p = np.linalg.solve(system, -q.reshape(-1, order='F')).reshape((n, n), order='F')
    return 0.5 * (p + p.T)


def npc_lyapunov_matrix(h: float, q=((1.0, 0.0), (0.0, 1.0))) -> np.ndarray:
    """Return P for the NPC error dynamics with prediction interval h [s] and weight Q."""
    return solve_lyapunov(error_dynamics_matrix(h), np.asarray(q, dtype=float))
