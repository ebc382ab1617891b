"""The contracts every layer shares: process images, the target interface, the scanned-program
interface, fault codes, IEC timers. Imports nothing else of plc."""
