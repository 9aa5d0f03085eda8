"""The built-in search strategies, one module each, built by name through `search.registry`.

| name        | what it does                                                          |
|-------------|-----------------------------------------------------------------------|
| `grid`      | coarse-to-fine grid, one factor line at a time (the paper's search)    |
| `bisection` | bisects each gravity factor's fall boundary, then scans Coriolis ones  |
| `cmaes`     | CMA-ES from the `cma` package, bounds handled by `cma`                 |
| `random`    | uniform random search in the box: the floor every strategy must beat  |
| `response-fit` | fits the closed-loop equations to the recorded readings (METHOD 9) |
| `response-fit-friction` | the same, also fitting unknown joint friction              |
| `secant`    | secant root-finding on the squared per-joint frequency, from standing  |

Importing this package imports none of them (the registry names them lazily).
"""
