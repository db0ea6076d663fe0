"""Entry point of ``dmzoo.recipes.modulation_cost`` in a source checkout (see that module)."""
from dmzoo.recipes.modulation_cost import main

if __name__ == "__main__":
    main()
