"""What a diverging run raises: the iteration, the non-finite terms, the last good checkpoint."""
import math
from typing import Dict, Mapping

import torch
from mmengine.logging import MessageHub


class DivergenceError(RuntimeError):
    """A loss term or the gradient norm is NaN or infinite."""


def non_finite_terms(log_vars: Mapping[str, object]) -> Dict[str, float]:
    """The entries of a loss dict (tensors or floats) that are not finite, as floats.

    One host synchronisation for the whole dict in the usual all-finite case, not one per term.
    """
    device = next((v.device for v in log_vars.values() if torch.is_tensor(v)), 'cpu')
    values = [
        value.detach().float().mean() if torch.is_tensor(value) else torch.tensor(
            float(value), device=device) for value in log_vars.values()
    ]
    if not values or bool(torch.isfinite(torch.stack(values)).all()):
        return {}
    return {
        name: float(value)
        for name, value in zip(log_vars, values) if not math.isfinite(float(value))
    }


def divergence_message(bad: Mapping[str, float]) -> str:
    """'iteration N: non-finite ...; last good checkpoint ...' from the runner's message hub."""
    hub = MessageHub.get_current_instance()
    iteration = hub.get_info('iter')
    where = f'iteration {iteration + 1}' if iteration is not None else 'this iteration'
    terms = ', '.join(f'{name}={value}' for name, value in bad.items())
    checkpoint = hub.get_info('last_ckpt')
    resume = (f'last good checkpoint: {checkpoint} (tools/train.py CONFIG --resume '
              f'{checkpoint})' if checkpoint else 'no checkpoint written yet')
    return f'{where}: non-finite {terms}; the step was not applied; {resume}'
