"""nlpplan: optimal view path planning for visual SLAM (continuous NLP in CasADi)."""

__version__ = "0.1.0"
