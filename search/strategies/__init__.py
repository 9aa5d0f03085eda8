"""The built-in search strategies; importing this package registers them.

| name        | what it does                                                          |
|-------------|-----------------------------------------------------------------------|
| `grid`      | coarse-to-fine grid, one factor line at a time (the paper's search)    |
| `bisection` | bisects each gravity factor's fall boundary, then scans Coriolis ones  |
| `cmaes`     | CMA-ES from the `cma` package, bounds handled by `cma`                 |
| `random`    | uniform random search in the box: the floor every strategy must beat  |
"""

from search.strategies.bisection import Bisection
from search.strategies.cmaes import CMAES
from search.strategies.grid import Grid
from search.strategies.random_search import RandomSearch

__all__ = ["Bisection", "CMAES", "Grid", "RandomSearch"]
