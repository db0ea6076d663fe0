"""Entry point of ``dmzoo.recipes.nyu_sampling`` in a source checkout (see that module)."""
from dmzoo.recipes.nyu_sampling import main

if __name__ == "__main__":
    main()
