"""suitlink.transport"""
