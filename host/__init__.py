"""suitlink.host"""
