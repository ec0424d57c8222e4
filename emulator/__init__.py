"""suitlink.emulator"""
