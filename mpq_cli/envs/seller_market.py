"""The seller's market (thesis 4.1.1; Kephart and Tesauro's price war): two stores, one
product bought at cost C, 100 buyers. Shoppers buy from the cheaper store (a tie splits
them evenly); the others pick a store at random. Pure functions of the prices, shared by
the seller environment, its protocol and the benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SellerMarket:
    """Constants of the market, with expected (not sampled) random buyers."""

    shoppers: int = 90
    """Buyers who buy from the cheaper store; a tie splits them evenly."""
    random_buyers: int = 10
    """Buyers who pick either store with probability 1/2."""
    cost: float = 0.0
    """C, what a store pays the wholesaler per unit ($)."""
    max_price: float = 100.0
    """Prices run over C + 0 .. C + max_price ($)."""
    price_step: float = 1.0
    """Granularity of prices ($); the thesis uses 1 and remarks on 10 cents (4.1.6)."""

    def prices(self) -> np.ndarray:
        n = int(round(self.max_price / self.price_step)) + 1
        return self.cost + self.price_step * np.arange(n, dtype=np.float64)

    def profit(self, own: np.ndarray | float, other: np.ndarray | float) -> np.ndarray:
        """A store's expected profit over one period at price ``own`` against ``other``."""
        own = np.asarray(own, dtype=np.float64)
        other = np.asarray(other, dtype=np.float64)
        share = np.where(own < other, 1.0, np.where(own == other, 0.5, 0.0))
        buyers = self.shoppers * share + self.random_buyers / 2
        return (own - self.cost) * buyers

    def myopic_price(self, other: np.ndarray | float) -> np.ndarray:
        """The price maximising the immediate profit against ``other`` (ties: the higher)."""
        other = np.asarray(other, dtype=np.float64)
        p = self.prices()
        table = self.profit(p[None, :], other.reshape(-1, 1))  # (n_other, n_prices)
        # argmax takes the first maximum; scan from the top for the higher price
        best = p.size - 1 - np.argmax(table[:, ::-1], axis=1)
        return p[best].reshape(other.shape)
