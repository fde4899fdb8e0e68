"""The Q-network of DOP (Sec. 3.1) in NumPy: layers with hand-written backprop, Adam, training.

    QNetwork  conv -> max-pool -> dense ReLU -> dense, and Eq. 1's TD loss (qnet.py)
    Adam      Kingma & Ba 2015, Algorithm 1 (adam.py)

layers.py holds the reference forward/backward pairs; kernel.py and kernel_grad.py the
Numba kernels the network runs (one call a forward, one a backward); fused.py the
earlier BLAS formulation, kept as a second fast path to test and benchmark against;
batch.py the mini-batches it trains on; train.py Q_theta.UPDATE; checkpoint.py the .npz
format.
"""

from refdop.nn.adam import Adam
from refdop.nn.qnet import QNetwork

__all__ = ["Adam", "QNetwork"]
