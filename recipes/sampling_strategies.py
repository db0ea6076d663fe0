"""Entry point of ``dmzoo.recipes.sampling_strategies`` in a source checkout (see that module)."""
from dmzoo.recipes.sampling_strategies import main

if __name__ == "__main__":
    main()
