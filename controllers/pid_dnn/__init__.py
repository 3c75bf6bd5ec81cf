"""The paper's dynamic neural network and the hybrid PID-DNN controller (Sections 3-5).

* :mod:`~controllers.pid_dnn.data`: excitation recordings -> training arrays
  (zero-phase filtering, decimation to the network's interval, time-block split);
* :mod:`~controllers.pid_dnn.model`: the 5-7-1 network, its scaling, numpy
  inference batched over members, the versioned JSON file;
* :mod:`~controllers.pid_dnn.training`: offline series-parallel training as an
  inverse model (torch, one thread), the paper's error figures, Fig. 8;
* :mod:`~controllers.pid_dnn.controller`: :class:`PIDDNN`, u = sat(u_DNN + u_PID),
  with optional feedback-error learning online (eqs. 18-19);
* :mod:`~controllers.pid_dnn.pipeline`: record, train, tune and compare, the stages
  that regenerate the shipped files (``pam-gym record``, ``pam-gym train-dnn``).

Its PID gains are tuned by :func:`controllers.tuning.piddnn_problem`, on the PSO-PID's
scenarios and cost.

torch is imported by the training module only; inference never uses it.
"""

from controllers.pid_dnn.controller import PIDDNN, PRETRAINED_DIR
from controllers.pid_dnn.model import DNN, ModelFileError

__all__ = ["PIDDNN", "DNN", "ModelFileError", "PRETRAINED_DIR"]
