"""`python -m search.bench`: the benchmark's command line."""

from search.bench.cli import main

raise SystemExit(main())
