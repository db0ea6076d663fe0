"""Entry point of ``dmzoo.recipes.loss_ablation`` in a source checkout (see that module)."""
from dmzoo.recipes.loss_ablation import main

if __name__ == "__main__":
    main()
