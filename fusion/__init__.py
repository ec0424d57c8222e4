"""suitlink.fusion"""
