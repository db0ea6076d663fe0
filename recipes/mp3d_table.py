"""Entry point of ``dmzoo.recipes.mp3d_table`` in a source checkout (see that module)."""
from dmzoo.recipes.mp3d_table import main

if __name__ == "__main__":
    main()
